"""Writes ``rl-macro-layout.json`` beside this file with foxglove-sdk's layout API (``foxglove.layouts``):
force against F_max, dT_hat / dT_hi / bound (and its groove-heat term) against dT_max, the IR image, a 3D panel with the tool tip and
the path, and the events log. Topics: ``docs/live.md``. Run: ``python data/foxglove/make_layout.py``."""

from pathlib import Path

import foxglove.layouts as fl


def series(value: str, label: str, color: str, dashed: bool = False) -> fl.PlotSeries:
    return fl.PlotSeries(value=value, label=label, color=color, timestamp_method="receiveTime",
                         line_style="dashed" if dashed else None)


def layout() -> fl.Layout:
    force = fl.PlotPanel(title="Force [N] against F_max", config=fl.PlotConfig(paths=[
        series("/live/force.f", "|F| (200 Hz)", "#9aa0a6"),
        series("/live/f_rms.f_rms", "F_rms", "#1f77b4"),
        series("/live/f_rms.f_max", "F_max", "#d62728", dashed=True)], show_legend=True))
    heat = fl.PlotPanel(title="Temperature rise [C] against dT_max", config=fl.PlotConfig(paths=[
        series("/runtime/belief.dT_hat", "dT_hat", "#ff7f0e"),
        series("/runtime/belief.dT_hi", "dT_hi", "#8c564b"),
        series("/runtime/belief.dT_bound", "thermal bound", "#2ca02c"),
        series("/runtime/belief.dT_groove", "groove term (in the bound)", "#bcbd22"),
        series("/runtime/belief.dT_max", "dT_max", "#d62728", dashed=True)], show_legend=True))
    action = fl.PlotPanel(title="Feed [mm/s]: policy and sent", config=fl.PlotConfig(paths=[
        series("/runtime/action.policy.v_f", "policy v_f", "#9467bd", dashed=True),
        series("/runtime/action.sent.v_f", "sent v_f", "#17becf")], show_legend=True))
    image = fl.ImagePanel(title="IR /thermal/raw", config=fl.ImageConfig(
        image_mode=fl.ImageModeConfig(image_topic="/thermal/raw")))
    scene = fl.ThreeDeePanel(title="Tool tip and path", config=fl.ThreeDeeConfig(follow_tf="tool_tip",
                                                                                  fixed_frame="iiwa_link_0"))
    logs = fl.LogPanel(title="Events", config=fl.LogConfig(topic_to_render="/events"))
    plots = fl.SplitContainer(direction="column", items=[fl.SplitItem(content=p) for p in (force, heat, action)])
    right = fl.SplitContainer(direction="column", items=[fl.SplitItem(content=image), fl.SplitItem(content=scene),
                                                         fl.SplitItem(content=logs)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=plots), fl.SplitItem(proportion=2, content=right)]))


if __name__ == "__main__":
    out = Path(__file__).with_name("rl-macro-layout.json")
    out.write_text(layout().to_json() + "\n")
    print(out)
