"""The shipped Foxglove layout is the generator's output and names the recorded topics."""

from __future__ import annotations

import json
from pathlib import Path

from fleet.observe.layout import layout_json

LAYOUT = Path(__file__).resolve().parents[2] / "deploy" / "foxglove-layout.json"


def test_shipped_layout_is_current():
    assert LAYOUT.read_text(encoding="utf-8") == layout_json()
    text = json.dumps(json.loads(LAYOUT.read_text(encoding="utf-8")))
    for needle in ("/scene/robots", "/robot/1/cmd_vel.v_m_s", "/robot/1/status.latency_p50_ms"):
        assert needle in text
