"""The REST API (FastAPI). Needs no torch: it only reads task specs and enqueues worker tasks."""
