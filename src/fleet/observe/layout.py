"""The Foxglove layout shipped as ``deploy/foxglove-layout.json`` (foxglove-sdk's ``layouts``).

Panels: the 3D scene (``/scene/*`` in the ``world`` frame), a plot of every robot's commanded
speed (``/robot/<id>/cmd_vel.v_m_s``, m/s), a plot of sense-to-command latency
(``/robot/<id>/status.latency_p50_ms``, ms) and a table of robot 1's status. Regenerate with
``python -m fleet.observe.layout > deploy/foxglove-layout.json``.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence

import foxglove.layouts as fl

from fleet.observe.scene import FRAME_ID, SCENE_OBSTACLES, SCENE_ROBOTS, SCENE_SONAR

__all__ = ["layout_json"]


def layout_json(robot_ids: Sequence[int] = (1, 2, 3)) -> str:
    """The layout as JSON text, with plot series for ``robot_ids``."""
    scene = fl.ThreeDeePanel(
        config=fl.ThreeDeeConfig(
            follow_tf=FRAME_ID,
            topics={
                t: fl.BaseRendererSceneUpdateTopicSettings(visible=True)
                for t in (SCENE_ROBOTS, SCENE_SONAR, SCENE_OBSTACLES)
            },
        )
    )
    speeds = fl.PlotPanel(
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value=f"/robot/{r}/cmd_vel.v_m_s", label=f"v{r} m/s")
                for r in robot_ids
            ]
        )
    )
    latency = fl.PlotPanel(
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(
                    value=f"/robot/{r}/status.latency_p50_ms", label=f"p50 latency {r} ms"
                )
                for r in robot_ids
            ]
        )
    )
    table = fl.TablePanel(config=fl.TableConfig(topic_path=f"/robot/{robot_ids[0]}/status"))
    layout = fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=2, content=scene),
                fl.SplitItem(
                    proportion=1,
                    content=fl.SplitContainer(
                        direction="column",
                        items=[
                            fl.SplitItem(proportion=1, content=speeds),
                            fl.SplitItem(proportion=1, content=latency),
                            fl.SplitItem(proportion=1, content=table),
                        ],
                    ),
                ),
            ],
        )
    )
    return json.dumps(json.loads(layout.to_json()), indent=2) + "\n"


if __name__ == "__main__":
    sys.stdout.write(layout_json())
