"""The Foxglove layout for casterbrake's channels (firmware_py/log_channels.py), built with
the Foxglove SDK's layout types: ``docs/foxglove/casterbrake-layout.json``, the same panels
for a live bridge and a recorded MCAP file. Import it in Foxglove (Layouts → Import from
file). ``python -m tools.foxglove_layout [FILE]`` writes it again (a test checks that the
shipped file is what this builds)."""

from __future__ import annotations

import sys
from pathlib import Path

from firmware_py import log_channels as lc

SHIPPED = Path(__file__).resolve().parents[1] / "docs" / "foxglove" / "casterbrake-layout.json"


def build() -> str:
    import foxglove.layouts as fl

    def plot(title: str, *fields: str, label: str) -> fl.PlotPanel:
        return fl.PlotPanel(title=title, config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=f"{lc.CYCLE_TOPIC}.{f}", timestamp_method="receiveTime")
                   for f in fields], y_axis_label=label, show_legend=True,
            legend_display="top", x_axis_val="timestamp"))
    three_d = fl.ThreeDeePanel(title="Pose (world → base_link)", config=fl.ThreeDeeConfig(
        follow_tf=lc.ROBOT_FRAME, fixed_frame=lc.WORLD_FRAME))
    states = fl.StateTransitionsPanel(title="State and mode", config=fl.StateTransitionsConfig(
        paths=[fl.StateTransitionsSeries(value=f"{lc.STATE_TOPIC}.state", label="state"),
               fl.StateTransitionsSeries(value=f"{lc.STATE_TOPIC}.mode", label="mode")]))
    events = fl.LogPanel(title="Events", config=fl.LogConfig(topic_to_render=lc.EVENTS_TOPIC))
    fault = fl.RawMessagesPanel(title="State, FAULT reason", config=fl.RawMessagesConfig(
        topic_path=lc.STATE_TOPIC))
    left = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=three_d, proportion=2), fl.SplitItem(content=states),
        fl.SplitItem(content=fault)])
    right = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=plot("Handle force", "human_force_n", "desired_force_n",
                                  "achieved_force_n", label="N")),
        fl.SplitItem(content=plot("Handle moment", "human_moment_nm", "desired_moment_nm",
                                  "achieved_moment_nm", label="N·m")),
        fl.SplitItem(content=plot("Brake torques", "brake_torque_nm_0", "brake_torque_nm_1",
                                  label="N·m")),
        fl.SplitItem(content=plot("Speed", "vx_m_s", "wz_rad_s", label="m/s, rad/s")),
        fl.SplitItem(content=events)])
    layout = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(content=left), fl.SplitItem(content=right, proportion=1.4)]))
    return layout.to_json()


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    target = Path(args[0]) if args else SHIPPED
    target.write_text(build() + "\n")
    print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
