"""Configuration: scenario files (pydantic, errors naming the field), solver settings,
polygon arenas, robot profiles and the built-in scenarios (``scenarios/*.toml``).  May import:
``model``.
"""
