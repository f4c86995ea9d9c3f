"""Streaming ``multipart/form-data`` upload for POST /jobs.

The body is parsed as it arrives and the ``file`` part is written straight to
``input.<ext>`` in the job's directory, so an upload is never whole in memory and
the size limit is enforced while streaming.  Starlette's own form parser is not
used because it spools every file before the endpoint runs and has no file-size
limit.
"""

from __future__ import annotations

import errno
import math
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import anyio
from python_multipart.exceptions import MultipartParseError
from python_multipart.multipart import MultipartParser, MultipartState, parse_options_header
from starlette.requests import ClientDisconnect, Request

from .problems import BASE, ProblemError, insufficient_storage
from .processes import CLOUD_MEDIA_TYPES


FILE_FIELD, PARAMS_FIELD, PROCESS_FIELD = "file", "params", "process"
TEXT_FIELDS = (PARAMS_FIELD, PROCESS_FIELD)
MAX_FIELD_BYTES = 64 * 1024
# After refusing an upload, read (and drop) this much more of the body so the
# client gets to read our answer instead of a reset connection; past it, stop.
DRAIN_BYTES = 64 * 1024 * 1024


@dataclass
class Upload:
    path: Path  # input.<ext> in the job directory
    ext: str  # lower-case extension without the dot
    size: int  # bytes of the file part
    fields: dict[str, str] = field(default_factory=dict)


def _too_large(max_bytes: int) -> ProblemError:
    return ProblemError(
        413, BASE + "payload-too-large",
        f"The upload is larger than the limit of {max_bytes / 1e6:g} MB "
        "(FEATDET_MAX_UPLOAD_MB).",
    )


def _too_slow(detail: str) -> ProblemError:
    # Connection: close, so the stalled client's socket is not kept for another request.
    return ProblemError(408, BASE + "upload-timeout", detail, headers={"Connection": "close"})


async def _chunks(request: Request, idle_s: float, total_s: float):
    """The request body's chunks, raising 408 when one is ``idle_s`` late or the whole
    body takes more than ``total_s`` (a slow-loris client must not hold a connection)."""
    stream = request.stream().__aiter__()
    deadline = time.monotonic() + total_s
    while True:
        left = deadline - time.monotonic()
        wait = min(idle_s, left)
        try:
            with anyio.fail_after(max(wait, 0.0)):
                chunk = await stream.__anext__()
        except StopAsyncIteration:
            return
        except TimeoutError:
            if wait < idle_s:
                raise _too_slow(f"The upload took longer than {total_s:g} s (FEATDET_UPLOAD_TIMEOUT) "
                                "and was abandoned.") from None
            raise _too_slow(f"No data arrived for {idle_s:g} s (FEATDET_UPLOAD_IDLE_TIMEOUT); the upload "
                            "was abandoned.") from None
        yield chunk


def _storage_problem(exc: OSError) -> ProblemError:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return insufficient_storage()
    raise exc  # anything else is a bug or a broken data dir: a logged 500


def extension_of(filename: str) -> str:
    # Only the extension of the client's file name is used, never the name itself.
    m = re.search(r"\.([A-Za-z0-9]{1,10})$", filename.strip())
    return m.group(1).lower() if m else ""


class _Receiver:
    """python-multipart callbacks writing the file part to disk."""

    def __init__(self, dest_dir: Path, max_bytes: int, extensions: tuple[str, ...]):
        self.dest_dir, self.max_bytes, self.extensions = dest_dir, max_bytes, extensions
        self.error: ProblemError | None = None
        self.upload: Upload | None = None
        self.fields: dict[str, str] = {}
        self._out: BinaryIO | None = None
        self._header_name = b""
        self._header_value = b""
        self._disposition = b""
        self._content_type = b""
        self._part: str | None = None  # "file", "field" or None (ignored)
        self._name = ""
        self._text = bytearray()

    def callbacks(self) -> dict:
        return {
            "on_part_begin": self.on_part_begin,
            "on_part_data": self.on_part_data,
            "on_part_end": self.on_part_end,
            "on_header_field": lambda d, s, e: setattr(self, "_header_name", self._header_name + d[s:e]),
            "on_header_value": lambda d, s, e: setattr(self, "_header_value", self._header_value + d[s:e]),
            "on_header_end": self.on_header_end,
            "on_headers_finished": self.on_headers_finished,
        }

    def fail(self, problem: ProblemError) -> None:
        if self.error is None:
            self.error = problem
        self.close_quietly()

    def close(self) -> None:
        out, self._out = self._out, None
        if out is not None:
            out.close()

    def close_quietly(self) -> None:
        try:
            self.close()
        except OSError:
            pass  # the upload is refused anyway

    def on_part_begin(self) -> None:
        self._disposition, self._part, self._name = b"", None, ""
        self._content_type = b""
        self._text = bytearray()

    def on_header_end(self) -> None:
        if self._header_name.lower() == b"content-disposition":
            self._disposition = self._header_value
        elif self._header_name.lower() == b"content-type":
            self._content_type = self._header_value
        self._header_name = self._header_value = b""

    def on_headers_finished(self) -> None:
        if self.error is not None:
            return
        _, options = parse_options_header(self._disposition)
        name = options.get(b"name", b"").decode("utf-8", "replace")
        self._name = name
        if name == FILE_FIELD:
            if self.upload is not None:
                return self.fail(ProblemError(422, BASE + "invalid-upload",
                                              "The form has more than one 'file' part; send one cloud per job.",
                                              field=FILE_FIELD))
            filename = options.get(b"filename", b"").decode("utf-8", "replace")
            ext = extension_of(filename)
            if ext not in self.extensions:  # no known extension: the part's declared media type
                media = parse_options_header(self._content_type)[0].decode("latin-1").lower()
                ext = CLOUD_MEDIA_TYPES.get(media, ext)
            if ext not in self.extensions:
                got = f"'.{ext}'" if ext else "no extension"
                return self.fail(ProblemError(
                    415, BASE + "unsupported-format",
                    f"Cannot tell the format of the uploaded file {filename!r} ({got}). "
                    f"Supported extensions: {', '.join('.' + e for e in self.extensions)}.",
                    field=FILE_FIELD))
            path = self.dest_dir / f"input.{ext}"
            try:
                self.dest_dir.mkdir(parents=True, exist_ok=True)
                self._out = open(path, "wb")
            except OSError as exc:
                return self.fail(_storage_problem(exc))
            self.upload = Upload(path, ext, 0)
            self._part = "file"
        elif name in TEXT_FIELDS:
            if name in self.fields:
                return self.fail(ProblemError(422, BASE + "invalid-upload",
                                              f"The form has more than one {name!r} part.", field=name))
            self._part = "field"
        else:
            self.fail(ProblemError(
                422, BASE + "invalid-upload",
                f"Unknown form field {name!r}. The form takes 'file' (the cloud) and, optionally, "
                "'params' (a JSON object) and 'process' (a process id).", field=name or "form"))

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        if self.error is not None:
            return
        if self._part == "file" and self._out is not None and self.upload is not None:
            # A plain write in the event loop: chunks are small sequential appends that
            # land in the page cache, cheaper than a thread hop per chunk.
            try:
                self._out.write(data[start:end])
            except OSError as exc:
                return self.fail(_storage_problem(exc))
            self.upload.size += end - start
        elif self._part == "field":
            self._text += data[start:end]
            if len(self._text) > MAX_FIELD_BYTES:
                self.fail(ProblemError(422, BASE + "invalid-upload",
                                       f"The {self._name!r} field is longer than {MAX_FIELD_BYTES // 1024} KiB.",
                                       field=self._name))

    def on_part_end(self) -> None:
        if self.error is not None:
            return
        if self._part == "file":
            try:
                self.close()
            except OSError as exc:  # the buffered tail did not fit
                return self.fail(_storage_problem(exc))
        elif self._part == "field":
            try:
                self.fields[self._name] = self._text.decode("utf-8")
            except UnicodeDecodeError:
                self.fail(ProblemError(422, BASE + "invalid-parameter",
                                       f"The {self._name!r} field is not valid UTF-8 text.", field=self._name))
        self._part = None


async def receive_upload(
    request: Request, dest_dir: Path, max_bytes: int, extensions: tuple[str, ...],
    *, idle_timeout_s: float = math.inf, timeout_s: float = math.inf,
) -> Upload:
    """Stream the form into ``dest_dir``; raise :class:`ProblemError` on any problem.

    ``idle_timeout_s``: most seconds between two chunks; ``timeout_s``: most seconds for
    the whole body (both answered 408).  On error the caller removes ``dest_dir``.
    """
    ctype, options = parse_options_header(request.headers.get("content-type", ""))
    boundary = options.get(b"boundary")
    if ctype != b"multipart/form-data" or not boundary:
        raise ProblemError(
            415, BASE + "invalid-upload",
            "POST /jobs takes a multipart/form-data body with a 'file' part (the cloud) "
            f"and an optional 'params' part (a JSON object); got content type "
            f"{request.headers.get('content-type', 'none')!r}.")
    length = request.headers.get("content-length")
    if length is not None and length.isdigit() and int(length) > max_bytes:
        if request.headers.get("expect", "").lower() == "100-continue" or int(length) > max_bytes + DRAIN_BYTES:
            # The client has not sent the body yet (or it is huge): answer at once.
            raise _too_large(max_bytes)
    receiver = _Receiver(dest_dir, max_bytes, extensions)
    parser = MultipartParser(boundary, receiver.callbacks())
    total = 0
    try:
        async for chunk in _chunks(request, idle_timeout_s, timeout_s):
            total += len(chunk)
            if receiver.error is not None:
                if total > max_bytes + DRAIN_BYTES:
                    break
                continue
            if total > max_bytes:
                receiver.fail(_too_large(max_bytes))
                continue
            try:
                parser.write(chunk)
            except MultipartParseError as exc:
                receiver.fail(ProblemError(400, BASE + "invalid-upload",
                                           f"The multipart body is malformed: {exc}."))
    except ClientDisconnect:
        receiver.fail(ProblemError(400, BASE + "invalid-upload", "The client closed the connection mid-upload."))
    except ProblemError as exc:  # too slow: no draining, answer at once
        receiver.fail(exc)
    finally:
        receiver.close_quietly()
    if receiver.error is not None:
        raise receiver.error
    if parser.state not in (MultipartState.END, MultipartState.END_BOUNDARY):
        raise ProblemError(400, BASE + "invalid-upload",
                           "The multipart body ends before its closing boundary (truncated upload?).")
    upload = receiver.upload
    if upload is None:
        raise ProblemError(422, BASE + "invalid-upload",
                           "The form has no 'file' part: upload the cloud as a file field named 'file'.",
                           field=FILE_FIELD)
    if upload.size == 0:
        raise ProblemError(422, BASE + "invalid-upload", "The uploaded file is empty.", field=FILE_FIELD)
    upload.fields = receiver.fields
    return upload


async def receive_body(request: Request, max_bytes: int, *, idle_timeout_s: float = math.inf,
                       timeout_s: float = math.inf) -> bytes:
    """The whole request body (a JSON execute request), at most ``max_bytes``.

    Same limits as :func:`receive_upload`: 413 past ``max_bytes`` (at once when the
    Content-Length says so), 408 when the body stalls or takes too long.
    """
    length = request.headers.get("content-length")
    if length is not None and length.isdigit() and int(length) > max_bytes:
        raise _too_large(max_bytes)
    body = bytearray()
    try:
        async for chunk in _chunks(request, idle_timeout_s, timeout_s):
            body += chunk
            if len(body) > max_bytes:
                raise _too_large(max_bytes)
    except ClientDisconnect:
        raise ProblemError(400, BASE + "invalid-upload", "The client closed the connection mid-request.") from None
    return bytes(body)
