"""A stand-in API for the supervisor tests (served through ``ITERS_APP_FACTORY``)."""
from fastapi import FastAPI


def create_app() -> FastAPI:
    app = FastAPI()

    @app.get("/api/v1/envs")
    def envs() -> list[dict]:
        return [{"name": "stub"}]

    return app
