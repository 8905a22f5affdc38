"""``fleet bench soak``: memory sampling and growth arithmetic, and one short real run."""

from __future__ import annotations

import json
import os

import pytest

from fleet.bench import soak


def test_rss_of_this_process_and_of_a_missing_one():
    assert soak.rss_kib(os.getpid()) > 1000
    assert soak.rss_kib(2**22 + 7) is None


def test_growth_is_measured_after_the_warmup():
    sampler = soak.RssSampler(1.0)
    # 100 MiB during warm-up start-up, then flat at 120 MiB, ending at 123 MiB: +2.5 %.
    sampler.samples["agent1"] = [(0, 100_000), (10, 120_000), (50, 121_000), (100, 123_000)]
    sampler.samples["sim"] = [(0, 50_000), (10, 50_000), (100, 60_000)]
    growth = sampler.growth(0.1)
    assert growth["agent1"]["rss_after_warmup_kib"] == 120_000
    assert growth["agent1"]["growth_percent"] == pytest.approx(2.5)
    assert growth["sim"]["growth_percent"] == pytest.approx(20.0)
    rows = {r["kind"]: r for r in soak.summarize(growth)}
    assert rows["sim"]["growth_max_percent"] == pytest.approx(20.0)
    assert "| agent " in soak.format_table(soak.summarize(growth))


@pytest.mark.slow
def test_short_soak_of_two_robots(tmp_path, capsys):
    code = soak.main(
        [
            "--robots",
            "2",
            "--duration-s",
            "6",
            "--sample-s",
            "0.5",
            "--out",
            str(tmp_path),
            "--json",
        ]
    )
    res = json.loads(capsys.readouterr().out)
    assert set(res["per_process"]) == {"sim", "agent1", "agent2", "master"}
    assert res["commands_accepted"] > 50
    assert res["processes_exited"] == []
    assert code == (0 if res["met"] else 1)
