"""Optional API keys: ``FEATDET_API_KEYS`` and ``Authorization: Bearer <key>``.

Without keys the service is open and every client sees every job.  With keys, every
``/jobs`` request and ``/metrics`` need a valid key (401 problem otherwise, with
``WWW-Authenticate: Bearer``), and each key sees only the jobs it submitted: another
key's job answers 404 exactly as if it did not exist.  ``/health``, ``/ready``, the
landing page, the sample and the API description stay open.  ``deps.OwnerDep`` is what
a request handler asks for; this module knows keys, not the running service.

Keys are compared in constant time (every configured key is compared, on SHA-256
digests), and a job's owner is stored as ``sha256:<hex digest of the key>``: the
store never holds a key.
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Iterable

from fastapi.security import HTTPBearer

from .problems import BASE, ProblemError

REALM = "featdet"

#: Documents the scheme in the OpenAPI document; the checks are ours (auto_error off).
bearer_scheme = HTTPBearer(
    auto_error=False,
    scheme_name="apiKey",
    description="An API key, as `Authorization: Bearer <key>`. Required when the server is "
    "configured with FEATDET_API_KEYS (then each key sees only its own jobs); ignored otherwise.",
)


def _digest(key: str) -> bytes:
    return hashlib.sha256(key.encode("utf-8", "surrogatepass")).digest()


def owner_id(key: str) -> str:
    """What the store keeps as the owner of a job submitted with ``key``."""
    return "sha256:" + _digest(key).hex()


class KeyRing:
    """The configured keys, as digests."""

    def __init__(self, keys: Iterable[str] = ()):
        self._digests = tuple(_digest(k) for k in keys)

    @property
    def enabled(self) -> bool:
        return bool(self._digests)

    def owner_of(self, token: str) -> str | None:
        """The owner id of ``token`` if it is a configured key, else None (constant time)."""
        presented = _digest(token)
        found: bytes | None = None
        for digest in self._digests:  # no early exit: the time does not tell which key
            if hmac.compare_digest(presented, digest):
                found = digest
        return None if found is None else "sha256:" + found.hex()


def _unauthorized(detail: str, error: str | None = None) -> ProblemError:
    challenge = f'Bearer realm="{REALM}"' + (f', error="{error}"' if error else "")
    return ProblemError(401, BASE + "unauthorized", detail, headers={"WWW-Authenticate": challenge})


def authenticate(ring: KeyRing, header: str | None) -> str | None:
    """The owner id of the ``Authorization`` header's key; None when ``ring`` has no keys
    (everyone sees all).  Raises a 401 :class:`ProblemError` for a missing, malformed or
    unknown key."""
    if not ring.enabled:
        return None
    if header is None:
        raise _unauthorized("This server requires an API key: send it as 'Authorization: Bearer <key>'.")
    scheme, _, token = header.strip().partition(" ")
    token = token.strip()
    if scheme.lower() != "bearer" or not token or " " in token:
        raise _unauthorized("The Authorization header must be 'Bearer <key>'.", "invalid_request")
    owner = ring.owner_of(token)
    if owner is None:
        raise _unauthorized("The API key is not valid.", "invalid_token")
    return owner
