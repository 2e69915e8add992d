"""API routers, mounted under ``/api/v1`` by :func:`iters.api.app.create_app`."""
