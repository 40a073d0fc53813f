"""Types and helpers shared by every layer: errors, job results, seeding, the worker environment.

Nothing here imports the rest of ballbot_lab (tests/test_imports.py checks it), so any module may
import from here without an arrow pointing upward or in a circle.
"""
