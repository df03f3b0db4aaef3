"""Training while a person labels: env steps per second against a run nobody waits for.

Two ``gapref train`` runs of the same command on Hopper-v5 (human-100's schedule shortened:
``--labels-initial``, ``--labels-per-round`` every ``--feedback-every`` steps, the web
default segment of 188 steps on both sides), one after the other:

- **web**: ``--teacher web``; a simulated person on the page's API (``/api/next``, then
  ``/api/answer`` ``--answer-every`` seconds after a pair's clips exist) answers every query.
  The clips render in their own process, the trainer waits only for the first round
  (``--label-while-training``, the web default).
- **baseline**: ``--teacher simulated_human``: the same labels, answered at once, no page,
  no clips.

The figure is the trainer's env steps per second over the steps after the first round
(``metrics.jsonl``'s ``rollout/steps_per_second``, one row per 1000 steps), the web run's
against the baseline's; the target is ≥ 0.8. The last line is
``labeling_over_baseline=<ratio>``.

    python benchmarks/labeling_throughput.py [--steps 8000] [--answer-every 3]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

from _common import save  # type: ignore[import-not-found]

URL = re.compile(r"Label at (http://[^/]+)/\?token=(\S+)")


def person(base: str, token: str, answer_every: float, stop: threading.Event) -> list[float]:
    """Answer every query on the page, ``answer_every`` s after its clips exist; returns the
    seconds each pair was waited for (its clips not yet rendered when first served)."""
    headers = {"X-Gapref-Token": token, "Content-Type": "application/json"}
    waited: list[float] = []
    while not stop.is_set():
        try:
            request = urllib.request.Request(f"{base}/api/next?labeler=bench", headers=headers)
            with urllib.request.urlopen(request, timeout=5) as response:
                data = json.load(response)
        except OSError:
            time.sleep(0.25)  # the page is not up yet, or already gone
            continue
        if data["query_id"] is None:
            time.sleep(0.25)
            continue
        served = time.monotonic()
        while not data["clips_ready"] and not stop.is_set():
            time.sleep(0.1)
            with urllib.request.urlopen(request, timeout=5) as response:
                data = json.load(response)
        waited.append(time.monotonic() - served)
        time.sleep(answer_every)
        body = {"query_id": data["query_id"], "choice": "left", "seconds": answer_every}
        body["labeler"] = "bench"
        answer = urllib.request.Request(
            f"{base}/api/answer", data=json.dumps(body).encode(), headers=headers, method="POST"
        )
        with contextlib.suppress(OSError):  # answered elsewhere, or the run ended
            urllib.request.urlopen(answer, timeout=5).close()
    return waited


def train(args: argparse.Namespace, out: Path, web: bool) -> tuple[list[dict], list[float]]:
    command = [
        sys.executable, "-m", "gapref.cli", "train", "--env", "Hopper-v5",
        "--method", "human-100", "--steps", str(args.steps), "--seed", "0",
        "--learning-starts", str(args.learning_starts),
        "--labels-initial", str(args.labels_initial),
        "--labels-per-round", str(args.labels_per_round),
        "--feedback-every", str(args.feedback_every),
        "--segment-length", "188", "--eval-every", str(10 * args.steps), "--no-progress",
        "--out", str(out),
    ]  # fmt: skip
    if web:
        command += ["--teacher", "web", "--port", str(args.port)]
    else:
        command += ["--teacher", "simulated_human"]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    stop, waited, thread = threading.Event(), [], None
    assert proc.stdout is not None
    for line in proc.stdout:
        match = URL.search(line)
        if web and match and thread is None:
            base, token = match[1], match[2]

            def run_person(base: str = base, token: str = token) -> None:
                waited.extend(person(base, token, args.answer_every, stop))

            thread = threading.Thread(target=run_person, daemon=True)
            thread.start()
    proc.wait()
    stop.set()
    if thread is not None:
        thread.join(10)
    if proc.returncode != 0:
        raise RuntimeError(f"gapref train exited with {proc.returncode}: {' '.join(command)}")
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    return rows, waited


def steps_per_second(rows: list[dict], after: int) -> float:
    """Mean env steps per second of the logged rows past ``after`` steps."""
    values = [
        row["rollout/steps_per_second"]
        for row in rows
        if "rollout/steps_per_second" in row and row["step"] > after
    ]
    return sum(values) / len(values)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=8000)
    parser.add_argument("--learning-starts", type=int, default=2000)
    parser.add_argument("--labels-initial", type=int, default=8)
    parser.add_argument("--labels-per-round", type=int, default=8)
    parser.add_argument("--feedback-every", type=int, default=2000)
    parser.add_argument("--answer-every", type=float, default=3.0)
    parser.add_argument("--port", type=int, default=8791)
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    after = args.learning_starts + args.feedback_every  # the steps after the first round
    figures = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, web in (("baseline", False), ("web", True)):
            started = time.monotonic()
            rows, waited = train(args, Path(tmp) / name, web)
            sps = steps_per_second(rows, after)
            labels = [row for row in rows if "feedback/labels_human" in row]
            figures[name] = {
                "steps_per_second": sps,
                "wall_seconds": time.monotonic() - started,
                "seconds_waited_for_clips": waited,
                "last_label_counts": {k: v for k, v in labels[-1].items() if "labels_" in k}
                if labels
                else {},
            }
            print(f"{name}: {sps:.1f} env steps/s after step {after}", flush=True)
    ratio = figures["web"]["steps_per_second"] / figures["baseline"]["steps_per_second"]
    path = save("labeling_throughput", {"args": vars(args), "runs": figures, "ratio": ratio})
    print(f"wrote {path}")
    print(f"labeling_over_baseline={ratio:.3f}")


if __name__ == "__main__":
    main()
