"""Runnable examples of overseer cells (`python -m demos.NAME`); see docs/your-cell.md."""
