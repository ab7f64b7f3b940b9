"""The live web dashboard of a cell (Starlette + uvicorn, plain HTML/JS from static/)."""
