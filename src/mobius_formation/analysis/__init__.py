"""Analysis without simulation: the feasibility of a problem (Tables I-II, the
hypotheses of the theorems, the post-design bounds) and convergence verdicts.  May import:
``model``, ``config``.
"""
