"""Helpers for the app's pure-ASGI middlewares."""

from starlette.types import Scope


def app_path(scope: Scope) -> str:
    """The request's path inside the app: ``scope["path"]`` without the ``root_path`` the app is
    mounted at (e.g. Ray Serve's ``route_prefix`` or a proxy's prefix), so the middlewares that
    guard ``/reconstruct`` find it under any prefix."""
    path: str = scope["path"]
    root: str = scope.get("root_path", "")
    if root and path.startswith(root):
        return path[len(root):] or "/"
    return path
