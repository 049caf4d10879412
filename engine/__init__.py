"""The in-process engine: a mission's world, coordinator and agents in one process (engine/local.py),
``hysense run --engine local`` (engine/run.py) and the library API over it (engine/api.py)."""
