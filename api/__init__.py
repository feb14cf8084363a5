"""HTTP service of fasmc-hil: start and stop HIL runs, report and stream them, keep them in SQLite.

`api.app.create_app(settings)` builds the FastAPI application; `fasmc-hil serve` runs it under uvicorn.
"""
