"""Render the soak test's figures (bench/out/soak.json) into docs/reliability.md.

    PYTHONPATH=. python -m pytest tests/service/test_soak.py -q   # writes bench/out/soak.json
    python tests/service/soak_report.py                           # rewrites the marked block

The block sits between ``<!-- BEGIN soak -->`` and ``<!-- END soak -->``.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SUMMARY = REPO / "bench" / "out" / "soak.json"
DOC = REPO / "docs" / "reliability.md"


def render(s: dict) -> str:
    refused = ", ".join(f"{n} `{t}`" for t, n in sorted(s["bad_refused_4xx"].items(), key=lambda kv: -kv[1]))
    faults = "; ".join(
        f"{f['fault']} at submission {f['at_submission']}" + (f" (back in {f['restart_s']} s)" if "restart_s" in f else "")
        for f in s["faults"])
    lat = s["job_latency_s"]
    rows = [
        ("Run", f"{s['date']}, commit `{s['commit']}`, {s['machine']}, backend {s['backend']}"),
        ("Clients / workers", f"{s['clients']} concurrent clients, {s['workers']} worker processes"),
        ("Inputs", f"{s['specs']} ({s['good_inputs']} good, {s['bad_inputs']} bad)"),
        ("POST /jobs answered", f"{s['jobs_submitted']} (accepted {s['jobs_accepted']}; "
                                f"{s['jobs_in_store']} jobs in the store afterwards, all final)"),
        ("Bad inputs", f"{s['bad_inputs']} tried: refused with 4xx: {refused}; "
                       f"{s['bad_failed_jobs']} failed jobs with the reader's or detector's message"),
        ("Faults injected", faults),
        ("Resubmitted after a fault", str(s["resubmitted_after_fault"])),
        ("Connection errors during the restart (retried)", str(s["connection_errors_during_restart"])),
        ("429 answers (retried after Retry-After)", str(s["throttled_429"])),
        ("Successful results = in-process `featdet.detect`", f"{s['matched_in_process_detect']} of {s['good_inputs']}"),
        ("Results fetched before the restart, identical after it", f"{s['results_intact_after_restart']} of "
                                                                    f"{s['results_checked_across_restart']}"),
        ("Internal errors / 5xx", f"{s['internal_errors']} / 0"),
        ("**Lost results**", f"**{s['lost_results']}**"),
        ("Wall time", f"{s['wall_s']} s"),
        ("Latency of a good job (submit to final, retries included)",
         f"p50 {lat['p50']} s, p95 {lat['p95']} s, max {lat['max']} s"),
    ]
    lines = ["| Figure | Value |", "| --- | --- |"] + [f"| {k} | {v} |" for k, v in rows]
    return "\n".join(lines)


def main() -> int:
    if not SUMMARY.is_file():
        print(f"no {SUMMARY}; run the soak test first", file=sys.stderr)
        return 1
    text = DOC.read_text(encoding="utf-8")
    block = render(json.loads(SUMMARY.read_text()))
    pattern = re.compile(r"(<!-- BEGIN soak -->\n)(?:.*?\n)?(<!-- END soak -->)", re.S)
    if not pattern.search(text):
        print(f"{DOC} has no <!-- BEGIN soak --> ... <!-- END soak --> block", file=sys.stderr)
        return 1
    DOC.write_text(pattern.sub(lambda m: m.group(1) + block + "\n" + m.group(2), text), encoding="utf-8")
    print(f"updated {DOC}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
