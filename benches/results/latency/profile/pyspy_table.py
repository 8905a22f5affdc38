"""Markdown tables of one process's profile: CPU per thread (from ``/proc/<pid>/task/*/stat``
over the window, joined by thread id with py-spy's names) and the functions holding the GIL
(py-spy ``record --gil --threads -f raw``), inclusive and self, in % of one core.

    python3 pyspy_table.py RAW RATE_HZ DURATION_S TIDS_JSON [TOP]

TIDS_JSON maps a thread id to [name, % of a core, of which kernel] over the same window.
"""

from __future__ import annotations

import json
import re
import sys
from collections import Counter, defaultdict

_SKIP = re.compile(r"threading\.py|<frozen runpy>|fleet/cli\.py|agent/cli\.py|master/cli\.py")


def _frames(stack: str) -> tuple[str, list[str]]:
    parts = stack.split(";")
    thread = re.sub(r"thread \(\d+\): ?", "", parts[0]) or "zenoh callback"
    frames = [re.sub(r" \((.*?):\d+\)", r" (\1)", f) for f in parts[1:]]
    return re.sub(r"\d+", "N", thread), frames


def main(raw: str, rate_hz: float, duration_s: float, tids: str, top: int = 25) -> None:
    budget = rate_hz * duration_s
    incl: Counter[str] = Counter()
    own: Counter[str] = Counter()
    names: dict[str, str] = {}
    total = 0
    with open(raw, encoding="utf-8") as f:
        for line in f:
            if not line.strip():
                continue
            stack, n_text = line.rstrip("\n").rsplit(" ", 1)
            n = int(n_text)
            m = re.match(r"thread \((\d+)\)", stack)
            thread, frames = _frames(stack)
            if m:
                names[m.group(1)] = thread
            total += n
            kept = [fr for fr in frames if not _SKIP.search(fr)]
            for fr in set(kept):
                incl[fr] += n
            if frames:
                own[frames[-1]] += n
    by: defaultdict[str, list[float]] = defaultdict(lambda: [0.0, 0.0])
    with open(tids, encoding="utf-8") as f:
        for tid, (name, cpu, kernel) in json.load(f).items():
            label = names.get(tid, f"{re.sub(r'[0-9]+', 'N', name)} (native)")
            by[label][0] += cpu
            by[label][1] += kernel
    print("| thread | % of a core | of which kernel |\n|---|---:|---:|")
    for label, (cpu, kernel) in sorted(by.items(), key=lambda kv: -kv[1][0]):
        if cpu > 0:
            print(f"| {label} | {cpu:.2f} | {kernel:.2f} |")
    print(f"| **process** | **{sum(v[0] for v in by.values()):.2f}** | |")
    print(f"\nGIL held in {total} of {budget:.0f} samples: {100 * total / budget:.2f}% of a core.")
    for title, counts in (("inclusive", incl), ("self", own)):
        print(f"\n| function ({title}, GIL held) | % of a core | share |\n|---|---:|---:|")
        for fr, n in counts.most_common(top):
            print(f"| `{fr}` | {100 * n / budget:.3f} | {100 * n / total:.0f}% |")


if __name__ == "__main__":
    a = sys.argv[1:]
    main(a[0], float(a[1]), float(a[2]), a[3], int(a[4]) if len(a) > 4 else 25)
