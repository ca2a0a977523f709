"""``HOST:PORT`` addresses of the live senders."""

from __future__ import annotations

DEFAULT_HOST = "127.0.0.1"


def parse_address(text: str | None, default_port: int) -> tuple[str, int]:
    """``HOST:PORT``, ``HOST`` or ``:PORT`` → ``(host, port)``; a clear ``ValueError`` otherwise."""
    text = (text or "").strip()
    host, sep, port_text = text.rpartition(":") if ":" in text else (text, "", "")
    host = host.strip("[]") or DEFAULT_HOST
    if not sep:
        return host, default_port
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"address {text!r}: port {port_text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"address {text!r}: port {port} is outside 0..65535")
    return host, port
