"""Posselt: a clinical what-if planner for the jaw (MuJoCo jaw, SAC motor control, surgical edits, metrics)."""

__version__ = "0.1.0"
