"""Environment variables a coordinator sets for the jobs it starts, whatever the executor."""

from __future__ import annotations

DB_ENV = "BALLBOT_LAB_DB"
"""Database a worker reads the clustering from when none is passed (default: ./results.sqlite)."""
