"""Simulation: ``simulate`` (continuous time, barrier-safe engines in ``engines/``, the
choice of engine), batches, the sampled-data loop, the sampled-data safety filter (one QP
per tick: used by the robot loop, the pre-flight and the batched sampled loop) and the
real-time controller.  May import: ``model``, ``config``, ``analysis``, ``results``.
"""
