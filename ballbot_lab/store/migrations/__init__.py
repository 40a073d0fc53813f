"""Alembic migrations of the results database (a package so that env.py ships in the wheel)."""
