"""Job callbacks: signed as Standard Webhooks do, sent only to allowlisted hosts.

The allowlist is the operator's (`--callback-allow HOST[:PORT]`). A callback URL is allowed
when every address its host resolves to is an address of an allowlisted host (for that port),
so a name that points at an internal address is refused whatever it is called. The check is
made at submission and again at each delivery, and the delivery connects to the address it
checked (no second lookup to rebind) and follows no redirect.
"""

from __future__ import annotations

import asyncio
import base64
import hashlib
import hmac
import logging
import socket
import time
from dataclasses import dataclass
from urllib.parse import urlsplit, urlunsplit

import httpx

from service.contract.fleet import callback_parts

log = logging.getLogger("mecaplan.callbacks")
DEFAULT_PORTS = {"http": 80, "https": 443}


class NotAllowed(Exception):
    pass


def secret_bytes(secret: str) -> bytes:
    """A Standard Webhooks secret is `whsec_` + base64; any other string is used as is."""
    secret = secret.strip()
    if secret.startswith("whsec_"):
        return base64.b64decode(secret.removeprefix("whsec_"))
    return secret.encode()


def sign(secret: bytes, msg_id: str, timestamp: int, body: bytes) -> str:
    signed = f"{msg_id}.{timestamp}.".encode() + body
    return "v1," + base64.b64encode(hmac.new(secret, signed, hashlib.sha256).digest()).decode()


@dataclass(frozen=True)
class Allowlist:
    entries: tuple[tuple[str, int | None], ...]

    @classmethod
    def parse(cls, specs: list[str] | tuple[str, ...]) -> Allowlist:
        entries = []
        for spec in specs:
            if spec.startswith("["):  # [IPv6]:PORT
                host, _, port = spec[1:].partition("]")
                port = port.removeprefix(":")
            else:
                host, _, port = spec.partition(":") if spec.count(":") == 1 else (spec, "", "")
            entries.append((host.lower(), int(port) if port else None))
        return cls(tuple(entries))

    async def resolve(self, url: str) -> tuple[str, int]:
        """The address to connect to for `url`, or NotAllowed saying why."""
        try:  # a URL stored before its checks existed may be malformed
            parts = callback_parts(url)
        except ValueError as error:
            raise NotAllowed(str(error)) from None
        if parts.scheme not in DEFAULT_PORTS or not parts.hostname:
            raise NotAllowed("a callback_url is an http or https URL with a host")
        port = parts.port or DEFAULT_PORTS[parts.scheme]
        allowed = set()
        for host, entry_port in self.entries:
            if entry_port in (None, port):
                allowed |= await _addresses(host, port)
        addresses = await _addresses(parts.hostname, port)
        if not addresses or not addresses <= allowed:
            raise NotAllowed(f"{parts.hostname}:{port} is not on the operator's callback "
                             f"allowlist")
        return sorted(addresses)[0], port


async def _addresses(host: str, port: int) -> set[str]:
    try:
        infos = await asyncio.get_running_loop().getaddrinfo(host, port,
                                                             type=socket.SOCK_STREAM)
    except OSError:
        return set()
    return {info[4][0] for info in infos}


@dataclass(frozen=True)
class Webhooks:
    secret: bytes
    allowlist: Allowlist
    retry_for_s: float = 600.0
    timeout_s: float = 10.0

    async def deliver(self, url: str, msg_id: str, body: bytes) -> bool:
        """POSTs `body` until a 2xx, with exponential backoff (1 s, 2 s, ... 60 s) for at most
        `retry_for_s`; the same webhook-id each time, so a receiver can drop repeats."""
        give_up, delay = time.monotonic() + self.retry_for_s, 1.0
        parts = urlsplit(url)
        async with httpx.AsyncClient(follow_redirects=False, timeout=self.timeout_s) as client:
            while True:
                try:
                    address, port = await self.allowlist.resolve(url)  # url checked here
                    # the Host header names the host and its port, never userinfo
                    host = f"[{parts.hostname}]" if ":" in parts.hostname else parts.hostname
                    host_header = f"{host}:{parts.port}" if parts.port else host
                    netloc = f"[{address}]:{port}" if ":" in address else f"{address}:{port}"
                    timestamp = int(time.time())
                    response = await client.post(
                        urlunsplit(parts._replace(netloc=netloc)), content=body,
                        headers={"host": host_header, "content-type": "application/json",
                                 "webhook-id": msg_id, "webhook-timestamp": str(timestamp),
                                 "webhook-signature": sign(self.secret, msg_id, timestamp,
                                                           body)},
                        extensions={"sni_hostname": parts.hostname})
                    if response.is_success:
                        return True
                    log.warning("callback %s for %s: HTTP %d", url, msg_id,
                                response.status_code)
                except (httpx.HTTPError, NotAllowed) as error:
                    log.warning("callback %s for %s: %s", url, msg_id, error)
                if time.monotonic() + delay > give_up:
                    log.error("callback %s for %s: given up", url, msg_id)
                    return False
                await asyncio.sleep(delay)
                delay = min(2 * delay, 60.0)
