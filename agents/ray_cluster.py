"""Ray addresses, checked without importing Ray or torch: the ``ray`` extra's install line and
a fast check that something listens at a ``HOST:PORT`` address (``train --ray-address`` and
``reproduce --ray-address`` both use it; Ray alone keeps retrying an empty address for
minutes)."""

from __future__ import annotations

import socket

__all__ = ["RAY_INSTALL", "check_reachable"]

#: How to install the optional ``ray`` extra, for the one-line errors where Ray is missing.
RAY_INSTALL = "pip install 'pymunk-fair[ray]'"


def check_reachable(address: str, timeout: float = 5.0) -> None:
    """A ``HOST:PORT`` address that nothing listens on fails fast here with a one-line
    RuntimeError naming ``--ray-address``. Other forms (``auto``, ``ray://...``) are left to
    Ray."""
    host, sep, port = address.rpartition(":")
    if not sep or not host or "/" in address or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        raise RuntimeError(
            f"--ray-address {address}: no Ray cluster answers there ({exc.strerror or exc})"
        ) from None
