"""Simulation: ``simulate`` (continuous time, barrier-safe engines in ``engines/``, the
choice of engine), batches, the sampled-data loop and the real-time controller.  May import:
``model``, ``config``, ``analysis``, ``results``.
"""
