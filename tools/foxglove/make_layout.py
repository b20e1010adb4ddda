"""Write logs/data/hotspot-layout.json (package data, written out by `hotspot layout`), the Foxglove layout for hotspot-swarm missions.

Built with the SDK's own layout types (foxglove.layouts), so the file follows the layout format
the SDK version pinned here writes. Panels (the topics are the live view's, logs/view.py, which
`hotspot replay play --foxglove` serves too and the robots' own logs partly carry):

* 3D "posterior mean": /fleet/posterior coloured by `mean`, cells, links, field, robots;
* 3D "posterior std": the same grid coloured by `std`, with the robots;
* Map: every /robot/<id>/location (Foxglove LocationFix);
* Log: every foxglove.Log topic (events, faults, mission lines);
* Raw Messages: /fleet/links (per-link delivery at each surfacing);
* Plot: robot 0's measurements against the truth (/robot/0/step, recordings and replay).

    python tools/foxglove/make_layout.py            # rewrite the file
    python tools/foxglove/make_layout.py --check    # exit 1 if the file is not what this writes
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import foxglove.layouts as fl

OUT = Path(__file__).resolve().parents[2] / "logs" / "data" / "hotspot-layout.json"  # package data
ROBOTS = range(8)  # topics of robots a mission does not have are simply absent


def _scene_topics(colour_field: str) -> dict:
    topics = {"/fleet/posterior": fl.BaseRendererGridTopicSettings(
        visible=True, color_mode="colormap", color_map="turbo", color_field=colour_field),
        "/mission/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
        "/mission/truth": fl.BaseRendererGridTopicSettings(visible=False, color_mode="colormap",
                                                           color_map="turbo", color_field="truth")}
    for t in ("/fleet/cells", "/fleet/comms"):
        topics[t] = fl.BaseRendererSceneUpdateTopicSettings(visible=colour_field == "mean")
    for r in ROBOTS:
        topics[f"/robot/{r}/scene"] = fl.BaseRendererSceneUpdateTopicSettings(visible=True)
    return topics


def three_d(title: str, colour_field: str) -> fl.ThreeDeePanel:
    return fl.ThreeDeePanel(title=title, config=fl.ThreeDeeConfig(
        follow_tf="lonlat", topics=_scene_topics(colour_field),
        camera_state=fl.ThreeDeeCameraState(perspective=False, distance=45.0, target=(-142.5, 22.0, 0.0),
                                            phi=0.0, theta_offset=90.0)))


def layout() -> fl.Layout:
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=3, content=three_d("posterior mean, cells, robots", "mean")),
            fl.SplitItem(proportion=2, content=fl.LogPanel(title="events and faults")),
        ])),
        fl.SplitItem(proportion=2, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=3, content=three_d("posterior std", "std")),
            fl.SplitItem(proportion=2, content=fl.PlotPanel(title="robot 0: measurement vs truth", config=fl.PlotConfig(
                paths=[fl.PlotSeries(value="/robot/0/step.measurement", label="measurement"),
                       fl.PlotSeries(value="/robot/0/step.true_value", label="truth")]))),
        ])),
        fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=1, content=fl.MapPanel(title="robots on the map")),
            fl.SplitItem(proportion=1, content=fl.RawMessagesPanel(
                title="per-link delivery", config=fl.RawMessagesConfig(topic_path="/fleet/links"))),
        ])),
    ]))


def text() -> str:
    return json.dumps(json.loads(layout().to_json()), indent=2, sort_keys=True) + "\n"


if __name__ == "__main__":
    if "--check" in sys.argv[1:]:
        ok = OUT.exists() and OUT.read_text() == text()
        print(f"{OUT}: {'up to date' if ok else 'differs from what make_layout.py writes'}")
        sys.exit(0 if ok else 1)
    OUT.write_text(text())
    print(f"wrote {OUT}")
