"""The labeling page: a person compares two clips and each answer goes straight into the store.

Import :mod:`gapref.web.app` for the server; this package needs FastAPI and uvicorn, which only
web runs use.
"""
