"""``featdet serve`` (run the service) and ``featdet submit`` (its command-line client).

``add_service_subcommands(subparsers)`` adds both to an argparse parser (the
``featdet`` CLI calls it); ``serve_main(argv)`` / ``submit_main(argv)`` run them
stand-alone, as does ``python -m service serve|submit``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


# -- serve ------------------------------------------------------------------------------
def _add_serve_arguments(p: argparse.ArgumentParser) -> None:
    from .settings import Settings

    def help_of(name: str) -> str:
        f = Settings.model_fields[name]
        return f"{f.description} [env {f.json_schema_extra['env']}]"  # type: ignore[index]

    p.add_argument("--host", help=help_of("host") + " (default 127.0.0.1)")
    p.add_argument("--port", type=int, help=help_of("port") + " (default 8000)")
    p.add_argument("--workers", type=int, metavar="N", help=help_of("workers"))
    p.add_argument("--store-path", type=Path, metavar="FILE", help=help_of("store_path"))
    p.add_argument("--executor", choices=["local", "dask"], help=help_of("executor") + " (default local)")
    p.add_argument("--dask-scheduler", metavar="ADDRESS", help=help_of("dask_scheduler"))
    p.add_argument("--data-dir", type=Path, metavar="DIR", help=help_of("data_dir") + " (default ./featdet-data)")
    p.add_argument("--max-upload-mb", type=float, metavar="MB", help=help_of("max_upload_mb") + " (default 200)")
    p.add_argument("--max-queue", type=int, metavar="N", help=help_of("max_queue") + " (default 32)")
    p.add_argument("--job-timeout", type=float, metavar="S", help=help_of("job_timeout_s") + " (default 3600)")
    p.add_argument("--job-attempts", type=int, metavar="N", help=help_of("job_attempts") + " (default 2)")
    p.add_argument("--max-points", type=int, metavar="N", help=help_of("max_points") + " (default 20000000)")
    p.add_argument("--cors-origins", metavar="LIST", help=help_of("cors_origins"))
    p.add_argument("--max-job-memory-mb", type=float, metavar="MB",
                   help=help_of("max_job_memory_mb") + " (default 0)")
    p.add_argument("--memory-budget-mb", type=float, metavar="MB",
                   help=help_of("memory_budget_mb") + " (default 0)")
    p.add_argument("--upload-idle-timeout", type=float, metavar="S",
                   help=help_of("upload_idle_timeout_s") + " (default 30)")
    p.add_argument("--upload-timeout", type=float, metavar="S", help=help_of("upload_timeout_s") + " (default 900)")
    p.add_argument("--max-jobs-per-key", type=int, metavar="N", help=help_of("max_jobs_per_key") + " (default 0)")
    p.add_argument("--fetch-allow", metavar="HOSTS", help=help_of("fetch_allow") + " (default: none)")
    p.add_argument("--sync-max-points", type=int, metavar="N", help=help_of("sync_max_points") + " (default 200000)")
    p.add_argument("--log-level", help=help_of("log_level") + " (default info)")
    p.add_argument("--log-format", choices=["json", "text"], help=help_of("log_format") + " (default json)")


def run_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from .app import create_app
    from .settings import Settings, SettingsError

    try:
        settings = Settings.load(
            host=args.host, port=args.port, workers=args.workers, data_dir=args.data_dir,
            max_upload_mb=args.max_upload_mb, max_queue=args.max_queue,
            job_timeout_s=args.job_timeout, job_attempts=args.job_attempts, max_points=args.max_points,
            cors_origins=args.cors_origins, log_level=args.log_level,
            max_job_memory_mb=args.max_job_memory_mb, memory_budget_mb=args.memory_budget_mb,
            upload_idle_timeout_s=args.upload_idle_timeout, upload_timeout_s=args.upload_timeout,
            max_jobs_per_key=args.max_jobs_per_key, fetch_allow=args.fetch_allow,
            sync_max_points=args.sync_max_points,
            log_format=args.log_format, executor=args.executor, dask_scheduler=args.dask_scheduler,
            store_path=args.store_path,
        )
    except SettingsError as exc:
        print(f"featdet serve: {exc}", file=sys.stderr)
        return EXIT_USAGE
    from .logs import configure_logging

    configure_logging(settings.log_level, settings.log_format, uvicorn=True)
    runs_on = (f"jobs on the Dask cluster at {settings.dask_scheduler}" if settings.executor == "dask"
               else f"{settings.workers} workers")
    print(
        f"featdet: serving on http://{settings.host}:{settings.port} "
        f"(data dir {settings.data_dir.resolve()}, {runs_on}); "
        f"open http://{settings.host}:{settings.port}/ in a browser (the web app), or curl it (JSON)",
        file=sys.stderr, flush=True,
    )
    # log_config=None keeps the JSON handlers configured above; our access log replaces uvicorn's.
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_config=None,
                log_level=settings.log_level, access_log=False, timeout_graceful_shutdown=10)
    return EXIT_OK


# -- submit -----------------------------------------------------------------------------
def _add_submit_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path, metavar="FILE", help="Point cloud to upload (.ply, .xyz, ...).")
    p.add_argument("--server", default=os.environ.get("FEATDET_SERVER", "http://127.0.0.1:8000"),
                   metavar="URL", help="Service URL [env FEATDET_SERVER] (default http://127.0.0.1:8000).")
    p.add_argument("--params", default=None, metavar="JSON",
                   help='Parameters as a JSON object, e.g. \'{"alpha": 0.1, "truth": "label"}\'.')
    p.add_argument("--process", default="featdet-detect", metavar="ID",
                   help="Process to run: featdet-detect (default), featdet-segment, featdet-lines or "
                   "featdet-reconstruct "
                   "(GET /processes on the server lists them); its own parameters go in --params too.")
    p.add_argument("--wait", action="store_true",
                   help="Wait for the job to finish, with a progress bar; print the results summary.")
    p.add_argument("-o", "--output", type=Path, metavar="OUT",
                   help="Save a result file here (implies --wait); its extension picks which: .ply the "
                   "labelled (segmented) cloud or featdet-reconstruct's mesh, .npy the labels (region ids), "
                   ".obj the polylines of featdet-lines or the mesh of featdet-reconstruct, .geojson the "
                   "polylines.")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="Give up waiting after S seconds (the job keeps running).")
    p.add_argument("--quiet", action="store_true", help="No progress bar.")


class _Progress:
    """A one-line progress bar on stderr (plain lines when stderr is not a terminal)."""

    WIDTH = 30

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.last = ""

    def show(self, info: dict[str, Any]) -> None:
        if self.quiet:
            return
        pct = int(info.get("progress", 0))
        fill = self.WIDTH * pct // 100
        line = f"[{'#' * fill}{'.' * (self.WIDTH - fill)}] {pct:3d}% {info.get('status')}: {info.get('message', '')}"
        if self.tty:
            sys.stderr.write("\r" + line[:120].ljust(min(len(self.last), 120)))
            sys.stderr.flush()
        elif line != self.last:
            print(line, file=sys.stderr, flush=True)
        self.last = line

    def done(self) -> None:
        if self.tty and self.last and not self.quiet:
            sys.stderr.write("\n")
            sys.stderr.flush()


def _problem_text(response: Any) -> str:
    try:
        body = response.json()
    except ValueError:
        return f"HTTP {response.status_code}: {response.text[:500]}"
    if isinstance(body, dict) and "detail" in body:
        where = f" [{body['field']}]" if body.get("field") else ""
        return f"{body.get('title', 'Error')} (HTTP {response.status_code}){where}: {body['detail']}"
    return f"HTTP {response.status_code}: {body}"


def run_submit(args: argparse.Namespace) -> int:
    import httpx

    def fail(msg: str, code: int = EXIT_FAILED) -> int:
        print(f"featdet submit: {msg}", file=sys.stderr)
        return code

    if not args.file.is_file():
        return fail(f"no such file: {args.file}", EXIT_USAGE)
    if args.params is not None:
        try:
            if not isinstance(json.loads(args.params), dict):
                return fail("--params must be a JSON object, e.g. '{\"alpha\": 0.1}'.", EXIT_USAGE)
        except json.JSONDecodeError as exc:
            return fail(f"--params is not valid JSON: {exc}", EXIT_USAGE)
    wait = args.wait or args.output is not None
    base = args.server.rstrip("/")
    key = os.environ.get("FEATDET_API_KEY", "").strip()
    headers = {"Authorization": f"Bearer {key}"} if key else {}
    try:
        with httpx.Client(base_url=base, timeout=httpx.Timeout(60.0, connect=10.0), headers=headers) as client:
            with open(args.file, "rb") as fh:
                data = {"params": args.params} if args.params is not None else {}
                if args.process != "featdet-detect":  # older servers know no 'process' field
                    data["process"] = args.process
                r = client.post("/jobs", files={"file": (args.file.name, fh)}, data=data or None)
            if r.status_code != 201:
                return fail(_problem_text(r))
            info = r.json()
            job_url = r.headers.get("location", f"/jobs/{info['jobID']}")
            if not wait:
                print(json.dumps(info, indent=2))
                return EXIT_OK
            return _wait(client, job_url, info, args, fail)
    except httpx.HTTPError as exc:
        return fail(f"cannot talk to {base}: {exc}")


def _wait(client: Any, job_url: str, info: dict[str, Any], args: argparse.Namespace, fail: Any) -> int:
    bar = _Progress(args.quiet)
    start, delay = time.monotonic(), 0.2
    try:
        while info["status"] in ("accepted", "running"):
            bar.show(info)
            if args.timeout is not None and time.monotonic() - start > args.timeout:
                bar.done()
                return fail(f"gave up after {args.timeout:g} s; job {info['jobID']} is still "
                            f"{info['status']} at {job_url}.")
            time.sleep(delay)
            delay = min(delay * 1.5, 2.0)
            r = client.get(job_url)
            if r.status_code != 200:
                bar.done()
                return fail(_problem_text(r))
            info = r.json()
    except KeyboardInterrupt:
        bar.done()
        print(f"featdet submit: interrupted; job {info['jobID']} goes on at {job_url} "
              f"(DELETE it to cancel).", file=sys.stderr)
        return EXIT_INTERRUPTED
    bar.show(info)
    bar.done()
    if info["status"] != "successful":
        return fail(f"job {info['jobID']} {info['status']}: {info.get('message', '')}")
    r = client.get(f"{job_url}/results")
    if r.status_code != 200:
        return fail(_problem_text(r))
    # The per-point arrays and the polylines go to files, not to the summary on stdout.
    summary = {k: v for k, v in r.json().items() if k not in ("labels", "segments", "lines")}
    if args.output is not None:
        fmt = {".npy": "npy", ".obj": "obj", ".geojson": "geojson"}.get(args.output.suffix.lower(), "ply")
        tmp = args.output.with_name(args.output.name + ".part")
        with client.stream("GET", f"{job_url}/results", params={"format": fmt}) as resp:
            if resp.status_code != 200:
                resp.read()
                return fail(_problem_text(resp))
            with open(tmp, "wb") as out:
                for chunk in resp.iter_bytes():
                    out.write(chunk)
        os.replace(tmp, args.output)
        summary["output"] = str(args.output)
    print(json.dumps(summary, indent=2))
    return EXIT_OK


# -- wiring -----------------------------------------------------------------------------
SERVE_HELP = "Run the detection web service."
SUBMIT_HELP = "Submit a cloud to a featdet service (optionally wait and download the result)."
SUBMIT_EPILOG = ("Exit status: 0 job accepted (or successful with --wait), 1 job failed or "
                 "was refused (the problem is printed), 2 usage error, 130 interrupted. "
                 "FEATDET_API_KEY, when set, is sent as 'Authorization: Bearer <key>'.")


def add_service_subcommands(subparsers: Any) -> None:
    """Add ``serve`` and ``submit`` to an ``argparse`` subparsers object.

    Each sets ``func`` (``args -> exit code``) on the parsed namespace.
    """
    serve = subparsers.add_parser("serve", help=SERVE_HELP, description=SERVE_HELP)
    _add_serve_arguments(serve)
    serve.set_defaults(func=run_serve)
    submit = subparsers.add_parser("submit", help=SUBMIT_HELP, description=SUBMIT_HELP, epilog=SUBMIT_EPILOG)
    _add_submit_arguments(submit)
    submit.set_defaults(func=run_submit)


def serve_main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="featdet serve", description=SERVE_HELP)
    _add_serve_arguments(p)
    return run_serve(p.parse_args(argv))


def submit_main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="featdet submit", description=SUBMIT_HELP, epilog=SUBMIT_EPILOG)
    _add_submit_arguments(p)
    return run_submit(p.parse_args(argv))


def main(argv: list[str] | None = None) -> int:
    """``python -m service {serve,submit,openapi}``."""
    from .openapi_export import add_openapi_subcommand

    p = argparse.ArgumentParser(prog="python -m service", description="featdet's web service.")
    sub = p.add_subparsers(dest="command", required=True)
    add_service_subcommands(sub)
    add_openapi_subcommand(sub)
    args = p.parse_args(argv)
    return int(args.func(args))
