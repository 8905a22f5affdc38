"""``fleet bench tls``: the summary and table from given latencies, and one short real run (two
secured routers as processes, real TLS sessions on 127.0.0.1)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fleet.bench import tls


def test_summary_and_table_from_latencies() -> None:
    latency = {"direct": [0.4, 0.5, None], "gateway": [0.9, 1.0, 1.1]}
    opens = {"direct": [4.0, 5.0], "gateway": [11.0, 12.0]}
    summary = tls.summarize(latency, opens)
    assert [s["path"] for s in summary] == list(tls.PATHS)
    assert (summary[0]["lost"], summary[0]["samples"]) == (1, 3)
    assert summary[1]["latency_ms"]["p50"] == pytest.approx(1.0)
    table = tls.format_table(summary, (1.0, 1.5))
    lines = table.splitlines()
    assert lines[0].startswith("fleet bench tls: put -> subscriber")
    assert lines[1].split() == [
        "path",
        "samples",
        "p50",
        "p99",
        "max",
        "lost",
        "open",
        "p50",
        "open",
        "p99",
    ]
    assert lines[3].split()[:2] == ["direct", "3"]


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_short_run_measures_both_paths(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    code = tls.main(["--samples", "50", "--opens", "2", "--out", str(tmp_path), "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0, doc["summary"]
    assert [s["path"] for s in doc["summary"]] == ["direct", "gateway"]
    assert all(s["samples"] == 50 and s["lost"] == 0 for s in doc["summary"])
    assert (tmp_path / "table.txt").read_text().startswith("fleet bench tls:")
