"""The Panel app of ``headmotion dashboard``: Tune, Monitor and Results.

Each browser session gets its own widgets and figures (:func:`build`); the tuner (the base
config) and the telemetry subscribers are shared by the sessions of one server. The app reads
the analysis, the simulator and the run's telemetry, and sends nothing but the supervisor's
safety requests on the run's command channel: it has no path to the stage.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
import panel as pn
from bokeh.models import ColumnDataSource, Range1d
from bokeh.plotting import figure

from headmotion.dashboard import results as files
from headmotion.dashboard.monitor import TelemetryHub, send_request
from headmotion.dashboard.tune import (
    KNOBS,
    TuneInputs,
    Tuner,
    TuneResult,
    head_motion_cases,
    margins_lines,
    mode_labels,
)
from headmotion.errors import UserError
from headmotion.runtime.telemetry import DEFAULT_TELEMETRY

COALESCE_MS = 10
"""Changes arriving within this long are computed once (a dragged slider)."""
MONITOR_REFRESH_MS = 250
LIVE_WINDOW_S = 20.0
LIVE_POINTS = int(LIVE_WINDOW_S * 50)
STALE_S = 2.0
"""Telemetry older than this is shown as stale."""
PALETTE = ("#7f7f7f", "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2")
SLIDER_RANGES: dict[str, tuple[float, float, float]] = {
    "kp": (0.0, 3.0, 0.01),
    "ki": (0.0, 30.0, 0.05),
    "kd": (0.0, 0.05, 0.0001),
    "tf": (0.0, 0.1, 0.0005),
    "fn": (0.2, 50.0, 0.1),
    "q": (0.2, 2.0, 0.01),
}
CSS = """
.hm-ok { color: #1a7f37; font-weight: 600; }
.hm-fail { color: #cf222e; font-weight: 600; }
"""
PAGE = """{% extends base %}
{% block postamble %}
<style>
  .hm-page-header { padding: 8px 10px 4px 10px; font-family: sans-serif; }
  .hm-page-header h2 { margin: 0; }
  .hm-page-header div { color: #666; }
</style>
{% endblock %}
{% block contents %}
<header class="hm-page-header">
  <h2>headmotion dashboard</h2>
  <div>base config: {{ base_config | e }}; units mm, N, s, V</div>
</header>
{{ embed(roots.app) }}
{% endblock %}
"""
"""The page around the app (a Panel template). Its header is in the HTML the server sends, so
a page read before its document arrives over the websocket, such as a plain
``chromium --headless --screenshot``, which shoots at the load event, shows the title, the base
config and Panel's loading spinner, not a blank page."""


LIVE_COLUMNS = {
    "t": "t_s",
    "force": "force_n",
    "reference": "force_reference_n",
    "position": "position_mm",
    "d_hat": "d_hat_mm",
}
"""Live plot column → telemetry field."""


def live_column(rows: list[dict[str, Any]], key: str) -> np.ndarray:
    """One telemetry field of ``rows`` as floats; a missed sample's ``null`` becomes NaN, a gap
    in the line (not a drop to 0)."""
    return np.array([np.nan if r.get(key) is None else r[key] for r in rows], dtype=float)


def _figure(title: str, x_label: str, y_label: str, **kwargs: Any) -> Any:
    plot = figure(
        title=title,
        x_axis_label=x_label,
        y_axis_label=y_label,
        height=260,
        sizing_mode="stretch_width",
        tools="pan,wheel_zoom,box_zoom,reset,save",
        **kwargs,
    )
    plot.toolbar.logo = None
    return plot


class TuneView:
    """The Tune tab of one session."""

    def __init__(self, tuner: Tuner) -> None:
        self.tuner = tuner
        defaults = tuner.defaults()
        self.inputs: dict[str, Any] = {}
        for name, (_, _, label) in KNOBS.items():
            start, end, step = SLIDER_RANGES[name]
            value = defaults.values[name]
            self.inputs[name] = pn.widgets.EditableFloatSlider(
                name=label,
                value=value,
                start=start,
                end=max(end, 2 * (value or 0.0)),
                step=step,
                format="0[.]00000",
                css_classes=[f"hm-{name}"],
                width=280,
            )
        self.mode = pn.widgets.Select(
            name="Mode", options=mode_labels(), value=defaults.mode, css_classes=["hm-mode"]
        )
        self.case = pn.widgets.Select(
            name="Head motion",
            options=head_motion_cases(tuner.base),
            value=defaults.case,
            css_classes=["hm-case"],
        )
        self.alert = pn.pane.Alert(
            "", alert_type="danger", visible=False, css_classes=["hm-error"], width=280
        )
        self.margins = pn.pane.HTML("", css_classes=["hm-margins"], sizing_mode="stretch_width")
        self.export = pn.widgets.FileDownload(
            callback=self._export,
            filename="tuned.toml",
            label="Export tuned config (TOML)",
            button_type="primary",
            css_classes=["hm-export"],
            width=280,
        )
        self.preview = pn.pane.Markdown("", css_classes=["hm-preview"], width=280)
        self.timing = pn.pane.HTML("", css_classes=["hm-timing"], styles={"color": "#666"})
        self.result: TuneResult | None = None
        self.revision = 0
        self._pending = False
        self._build_figures()
        for widget in [*self.inputs.values(), self.mode, self.case]:
            widget.param.watch(self._changed, "value")
        self.refresh()

    # -- figures ------------------------------------------------------------------------------

    def _build_figures(self) -> None:
        labels = mode_labels()
        self.fd_source = ColumnDataSource(
            {"f": [], **{label: [] for label in labels}}, name="hm-fd-source"
        )
        self.fd_plot = _figure(
            "|F/D| per mode (N/mm)",
            "frequency (Hz)",
            "|F/D| (N/mm)",
            x_axis_type="log",
            y_axis_type="log",
            name="hm-fd-plot",
        )
        self.fd_lines = {}
        for index, label in enumerate(labels):
            self.fd_lines[label] = self.fd_plot.line(
                "f",
                label,
                source=self.fd_source,
                color=PALETTE[index % len(PALETTE)],
                line_width=1.5,
                legend_label=label,
            )
        self.fd_plot.height = 540
        self.fd_plot.legend.click_policy = "hide"
        self.fd_plot.legend.label_text_font_size = "8pt"
        self.fd_plot.add_layout(self.fd_plot.legend[0], "below")

        self.bode_source = ColumnDataSource(
            {"f": [], "q_db": [], "gm_db": [], "q_deg": [], "gm_deg": []}, name="hm-bode-source"
        )
        self.mag_plot = _figure(
            "Q and G_m: magnitude", "frequency (Hz)", "dB", x_axis_type="log", name="hm-mag"
        )
        self.phase_plot = _figure(
            "Q and G_m: phase",
            "frequency (Hz)",
            "degrees",
            x_axis_type="log",
            x_range=self.mag_plot.x_range,
            name="hm-phase",
        )
        for plot, suffix in ((self.mag_plot, "db"), (self.phase_plot, "deg")):
            plot.line(
                "f", f"q_{suffix}", source=self.bode_source, color=PALETTE[2], legend_label="Q"
            )
            plot.line(
                "f", f"gm_{suffix}", source=self.bode_source, color=PALETTE[1], legend_label="G_m"
            )
            plot.legend.location = "bottom_left"
            plot.legend.label_text_font_size = "8pt"
        self.mag_plot.y_range = Range1d(start=-80.0, end=10.0)

        self.time_source = ColumnDataSource(
            {"t": [], "force": [], "reference": [], "d": [], "d_hat": []}, name="hm-time-source"
        )
        self.force_plot = _figure("Simulated contact force", "t (s)", "F (N)", name="hm-force")
        self.force_plot.line(
            "t", "force", source=self.time_source, color=PALETTE[1], legend_label="F measured"
        )
        self.force_plot.line(
            "t",
            "reference",
            source=self.time_source,
            color="black",
            line_dash="dashed",
            legend_label="F reference",
        )
        self.motion_plot = _figure(
            "Head motion d and its estimate d̂",
            "t (s)",
            "mm",
            x_range=self.force_plot.x_range,
            name="hm-motion",
        )
        self.motion_plot.line(
            "t", "d", source=self.time_source, color="black", legend_label="d (true)"
        )
        self.motion_plot.line(
            "t", "d_hat", source=self.time_source, color=PALETTE[2], legend_label="d̂ (estimate)"
        )
        for plot in (self.force_plot, self.motion_plot):
            plot.legend.location = "top_right"
            plot.legend.label_text_font_size = "8pt"

    # -- updates ------------------------------------------------------------------------------

    def current(self) -> TuneInputs:
        """What the widgets hold now."""
        values: dict[str, float | None] = {}
        for name, widget in self.inputs.items():
            value = widget.value
            values[name] = None if value is None else float(value)
        return TuneInputs(values, str(self.mode.value), str(self.case.value))

    def _changed(self, *_: Any) -> None:
        document = pn.state.curdoc
        if document is None or document.session_context is None:
            self.refresh()
            return
        if not self._pending:
            self._pending = True
            document.add_timeout_callback(self._deferred, COALESCE_MS)

    def _deferred(self) -> None:
        self._pending = False
        self.refresh()

    def refresh(self) -> None:
        """Validate the inputs; if they are good, recompute and redraw; otherwise say why."""
        inputs = self.current()
        try:
            result = self.tuner.evaluate(inputs)
        except UserError as exc:
            self.result = None
            with pn.io.hold():
                self.alert.object = (
                    f"<b>Not applied:</b> {exc}<br><i>The plots show the last accepted "
                    "inputs; nothing is exported.</i>"
                )
                self.alert.visible = True
                self.export.disabled = True
                self.margins.styles = {"opacity": "0.45"}
                self.preview.object = ""
            return
        self.result = result
        self.revision += 1
        with pn.io.hold():
            self.alert.visible = False
            self.export.disabled = False
            self.margins.styles = {"opacity": "1"}
            self._draw(result)

    def _draw(self, result: TuneResult) -> None:
        # numpy arrays go to the browser as binary buffers, lists as JSON text
        grid = result.frequency_hz
        data: dict[str, Any] = {"f": grid}
        for label in self.fd_lines:
            data[label] = result.disturbance_to_force.get(label, np.full(len(grid), np.nan))
        self.fd_source.data = data
        for label, line in self.fd_lines.items():
            line.glyph.line_width = 3.5 if label == result.mode else 1.5
        self.bode_source.data = {
            "f": grid,
            "q_db": result.q_db,
            "gm_db": result.gm_db,
            "q_deg": result.q_phase_deg,
            "gm_deg": result.gm_phase_deg,
        }
        r = result.response
        self.time_source.data = {
            "t": r["t_s"],
            "force": r["force_measured_n"],
            "reference": r["force_reference_n"],
            "d": r["d_mm"],
            "d_hat": r["d_hat_mm"],
        }
        rows = []
        for item, text, verdict in margins_lines(result):
            css = "" if verdict is None else ("hm-ok" if verdict else "hm-fail")
            rows.append(
                f"<tr><th style='text-align:left;padding-right:1em'>{item}</th>"
                f"<td class='{css}'>{text}</td></tr>"
            )
        self.margins.object = (
            f"<table data-revision='{self.revision}' class='hm-margins-table'>"
            + "".join(rows)
            + "</table>"
        )
        self.preview.object = "```toml\n" + self.tuner.export_toml(result) + "```"
        compute = result.compute_s
        self.timing.object = (
            f"update {self.revision}: computed in {1000 * compute['total']:.0f} ms "
            f"(analysis {1000 * compute['analysis']:.0f} ms, "
            f"simulation {1000 * compute['simulation']:.0f} ms)"
        )

    def _export(self) -> io.StringIO:
        if self.result is None:  # the button is disabled then; never export a rejected config
            return io.StringIO("")
        return io.StringIO(self.tuner.export_toml(self.result))

    def panel(self) -> Any:
        """The tab's layout: the inputs on the left, the numbers and the plots."""
        controls = pn.Column(
            pn.pane.Markdown("### PIDF force controller and Q-filter"),
            *self.inputs.values(),
            self.mode,
            self.case,
            self.alert,
            self.export,
            self.preview,
            width=310,
        )
        plots = pn.Column(
            self.margins,
            pn.Row(
                pn.pane.Bokeh(self.fd_plot, sizing_mode="stretch_width"),
                pn.Column(
                    pn.pane.Bokeh(self.mag_plot, sizing_mode="stretch_width"),
                    pn.pane.Bokeh(self.phase_plot, sizing_mode="stretch_width"),
                    sizing_mode="stretch_width",
                ),
                sizing_mode="stretch_width",
            ),
            pn.pane.Bokeh(self.force_plot, sizing_mode="stretch_width"),
            pn.pane.Bokeh(self.motion_plot, sizing_mode="stretch_width"),
            self.timing,
            sizing_mode="stretch_width",
        )
        return pn.Row(controls, plots, sizing_mode="stretch_width")


class MonitorView:
    """The Monitor tab of one session: live values of a run, and its safety requests."""

    def __init__(self, hub: TelemetryHub, attach: str | None, commands: str | None) -> None:
        self.hub = hub
        self.client: Any = None
        self.index = 0
        self.telemetry = pn.widgets.TextInput(
            name="Telemetry of headmotion run (--telemetry)",
            value=attach or DEFAULT_TELEMETRY,
            css_classes=["hm-attach"],
            width=320,
        )
        self.commands = pn.widgets.TextInput(
            name="Command channel (--commands)",
            value=commands or "",
            placeholder="as the run announces it",
            css_classes=["hm-commands"],
            width=320,
        )
        self.attach_button = pn.widgets.Button(
            name="Attach", button_type="primary", css_classes=["hm-attach-button"], width=120
        )
        self.attach_button.on_click(lambda _: self.attach())
        self.link = pn.pane.HTML("Not attached.", css_classes=["hm-link"])
        self.live = pn.pane.HTML("", css_classes=["hm-live"], sizing_mode="stretch_width")
        self.abort = pn.widgets.Button(
            name="ABORT: RETRACT",
            button_type="danger",
            css_classes=["hm-abort"],
            height=64,
            width=320,
        )
        self.abort.on_click(lambda _: self.request("RETRACT"))
        self.hold = pn.widgets.Button(
            name="HOLD", button_type="warning", css_classes=["hm-hold"], width=150
        )
        self.hold.on_click(lambda _: self.request("HOLD"))
        self.confirm = pn.widgets.Checkbox(
            name="I have checked the rig: re-arm", css_classes=["hm-confirm"]
        )
        self.rearm = pn.widgets.Button(
            name="Re-arm", button_type="default", disabled=True, css_classes=["hm-rearm"], width=150
        )
        self.confirm.param.watch(
            lambda event: setattr(self.rearm, "disabled", not event.new), "value"
        )
        self.rearm.on_click(lambda _: self.request("REARM"))
        self.reply = pn.pane.Alert("", alert_type="info", visible=False, css_classes=["hm-reply"])
        self.source = ColumnDataSource(
            {column: np.array([], dtype=float) for column in LIVE_COLUMNS}, name="hm-live-source"
        )
        self.force_plot = _figure("Force", "t (s)", "N", name="hm-live-force")
        self.force_plot.line("t", "force", source=self.source, color=PALETTE[1], legend_label="F")
        self.force_plot.line(
            "t",
            "reference",
            source=self.source,
            color="black",
            line_dash="dashed",
            legend_label="F reference",
        )
        self.position_plot = _figure(
            "Stage position x and estimated head motion d̂",
            "t (s)",
            "mm",
            x_range=self.force_plot.x_range,
            name="hm-live-position",
        )
        self.position_plot.line(
            "t", "position", source=self.source, color=PALETTE[3], legend_label="x"
        )
        self.position_plot.line(
            "t", "d_hat", source=self.source, color=PALETTE[2], legend_label="d̂"
        )
        for plot in (self.force_plot, self.position_plot):
            plot.legend.location = "top_left"
            plot.legend.label_text_font_size = "8pt"
        if attach:
            self.attach()

    def attach(self) -> None:
        """Subscribe to the telemetry endpoint in the field (or say why not)."""
        try:
            self.client = self.hub.client(str(self.telemetry.value))
        except UserError as exc:
            self.client = None
            self.link.object = f"<span class='hm-fail'>{exc}</span>"
            return
        self.index = max(0, self.client.received - LIVE_POINTS)
        self.source.data = {column: np.array([], dtype=float) for column in LIVE_COLUMNS}
        self.link.object = f"Attached to {self.client.endpoint}; waiting for telemetry..."

    def command_endpoint(self) -> str | None:
        """The command channel typed in, else the one the run announces, else ``None``."""
        typed = str(self.commands.value).strip()
        if typed:
            return typed
        return self.client.commands_endpoint() if self.client is not None else None

    def request(self, name: str) -> None:
        """Send a safety request; RETRACT needs no telemetry, so it works even when stale."""
        reply = send_request(
            self.command_endpoint(), name, confirm=name == "REARM" and bool(self.confirm.value)
        )
        if reply.get("ok"):
            self.reply.alert_type = "success"
            self.reply.object = (
                f"{name} sent; the supervisor takes it at the next sample. Watch the state above."
            )
        else:
            self.reply.alert_type = "danger"
            self.reply.object = f"{name} not sent: {reply.get('error')}"
        self.reply.visible = True
        if name == "REARM":
            self.confirm.value = False

    def update(self) -> None:
        """Pull new telemetry into the plots and the live values (a periodic callback)."""
        client = self.client
        if client is None:
            return
        rows, self.index = client.since(self.index)
        if rows:
            self.source.stream(
                {column: live_column(rows, key) for column, key in LIVE_COLUMNS.items()},
                rollover=LIVE_POINTS,
            )
        age = client.age_s()
        status = client.status
        if age is None:
            self.link.object = f"Attached to {client.endpoint}; no telemetry yet."
        else:
            fresh = age < STALE_S
            state = "live" if fresh else f"<span class='hm-fail'>stale ({age:.0f} s)</span>"
            self.link.object = (
                f"Attached to {client.endpoint}: {state}; {client.received} samples at "
                f"{status.get('rate_hz', '?')} Hz; commands on "
                f"{self.command_endpoint() or 'the default'}"
            )
        last = client.latest()
        if last is None:
            return

        def show(key: str, digits: int, unit: str) -> str:
            value = last.get(key)
            return "—" if value is None else f"{value:.{digits}f} {unit}"

        alarms = ", ".join(last.get("alarm_names") or []) or "none"
        seen = ", ".join(sorted(client.alarms_seen)) or "none"
        supervisor = last.get("supervisor", "?")
        css = "hm-ok" if supervisor == "ARMED" else "hm-fail"
        cells = [
            ("t (device)", show("t_s", 2, "s")),
            ("force F", show("force_n", 4, "N")),
            ("position x", show("position_mm", 4, "mm")),
            ("estimate d̂", show("d_hat_mm", 4, "mm")),
            ("procedure", str(last.get("procedure", "?"))),
            ("supervisor", f"<span class='{css}'>{supervisor}</span>"),
            ("alarms now", alarms),
            ("alarms seen", seen),
        ]
        self.live.object = (
            "<table class='hm-live-table'>"
            + "".join(
                f"<tr><th style='text-align:left;padding-right:1em'>{k}</th>"
                f"<td data-key='{k}'>{v}</td></tr>"
                for k, v in cells
            )
            + "</table>"
        )

    def panel(self) -> Any:
        """The tab's layout: the link and the safety requests, the live values and plots."""
        controls = pn.Column(
            self.telemetry,
            self.commands,
            self.attach_button,
            self.link,
            pn.pane.Markdown("### Safety requests"),
            self.abort,
            pn.Row(self.hold),
            self.confirm,
            self.rearm,
            self.reply,
            pn.pane.Markdown(
                "The dashboard sends only RETRACT, HOLD and a confirmed re-arm; the run's "
                "supervisor decides. It never drives the stage."
            ),
            width=340,
        )
        return pn.Row(
            controls,
            pn.Column(
                self.live,
                pn.pane.Bokeh(self.force_plot, sizing_mode="stretch_width"),
                pn.pane.Bokeh(self.position_plot, sizing_mode="stretch_width"),
                sizing_mode="stretch_width",
            ),
            sizing_mode="stretch_width",
        )


class ResultsView:
    """The Results tab of one session: output folders, their tables and figures."""

    def __init__(self, root: Path) -> None:
        self.root_input = pn.widgets.TextInput(
            name="Folder to browse", value=str(root), css_classes=["hm-results-root"], width=420
        )
        self.scan_button = pn.widgets.Button(
            name="Scan", button_type="primary", css_classes=["hm-scan"], width=100
        )
        self.scan_button.on_click(lambda _: self.scan())
        self.folders = pn.widgets.Select(name="Outputs", options={}, css_classes=["hm-folders"])
        self.folders.param.watch(lambda _: self.show(), "value")
        self.message = pn.pane.HTML("", css_classes=["hm-results-message"])
        self.content = pn.Column(sizing_mode="stretch_width", css_classes=["hm-results-content"])
        self.root = root
        self.scan()

    def scan(self) -> None:
        """List the output folders under the folder in the field."""
        try:
            root = Path(str(self.root_input.value)).expanduser().resolve()
            found = files.scan(root)
        except (NotADirectoryError, OSError) as exc:
            self.message.object = f"<span class='hm-fail'>{exc}</span>"
            self.folders.options = {}
            return
        self.root = root
        self.folders.options = {folder.label(root): str(folder.path) for folder in found}
        self.message.object = (
            f"{len(found)} output folders under {root}"
            if found
            else f"No outputs under {root}: run headmotion reproduce, faults, ... --out DIR here."
        )
        if found:
            self.folders.value = str(found[0].path)
        self.show()

    def show(self) -> None:
        """Show the files of the chosen folder."""
        value = self.folders.value
        if not value:
            self.content.objects = []
            return
        folder = Path(str(value))
        if not files.inside(self.root, folder):
            self.content.objects = [pn.pane.HTML("<span class='hm-fail'>outside the root</span>")]
            return
        objects: list[Any] = []
        for path in files.files_of(folder):
            title = pn.pane.HTML(f"<h4>{path.name}</h4>")
            try:
                if path.suffix == ".png":
                    objects += [title, pn.pane.PNG(str(path), width=720)]
                elif path.suffix == ".md":
                    text = files.read_text(path)
                    objects += [title, pn.pane.Markdown(text or "(too large to show)", width=900)]
                elif path.suffix in (".csv", ".parquet", ".sqlite"):
                    table = files.read_table(path)
                    objects += [
                        title,
                        pn.pane.DataFrame(table, max_rows=files.MAX_ROWS, index=False, width=900),
                    ]
                elif path.suffix == ".json":
                    objects += [title, pn.pane.JSON(files.read_json(path), depth=1, width=900)]
            except Exception as exc:  # a file being written, or not what its name says
                objects += [title, pn.pane.HTML(f"<span class='hm-fail'>cannot show: {exc}</span>")]
        self.content.objects = objects

    def panel(self) -> Any:
        """The tab's layout."""
        return pn.Column(
            pn.Row(self.root_input, self.scan_button),
            self.message,
            self.folders,
            self.content,
            sizing_mode="stretch_width",
        )


def build(
    tuner: Tuner,
    hub: TelemetryHub,
    attach: str | None = None,
    commands: str | None = None,
    results_root: Path | None = None,
) -> Any:
    """The app of one browser session.

    Parameters
    ----------
    tuner
        The base config of the Tune tab (shared by the sessions).
    hub
        The telemetry subscribers (shared by the sessions).
    attach
        A run's telemetry endpoint to attach to at once (the app then opens on Monitor).
    commands
        The run's command channel, when not the one the run announces.
    results_root
        The folder the Results tab browses (default: the current folder).

    Returns
    -------
    panel.Column
        The layout, with the three views as its ``tune``, ``monitor`` and ``results``; the
        page around it is :func:`page`.
    """
    tune = TuneView(tuner)
    monitor = MonitorView(hub, attach, commands)
    browse = ResultsView(results_root or Path.cwd())
    # dynamic: the browser holds the active tab only. Panel's Tabs otherwise lays every tab out
    # in one grid cell, the inactive ones hidden but sized, so each tab was as tall as the
    # tallest (a long Results entry made the Tune tab thousands of pixels too high).
    tabs = pn.Tabs(
        ("Tune", tune.panel()),
        ("Monitor", monitor.panel()),
        ("Results", browse.panel()),
        active=1 if attach else 0,
        sizing_mode="stretch_width",
        dynamic=True,
    )
    if pn.state.curdoc is not None and pn.state.curdoc.session_context is not None:
        pn.state.add_periodic_callback(monitor.update, period=MONITOR_REFRESH_MS)
    layout = pn.Column(tabs, sizing_mode="stretch_width")
    layout.tune = tune  # type: ignore[attr-defined]  # for tests and the benchmark
    layout.monitor = monitor  # type: ignore[attr-defined]
    layout.results = browse  # type: ignore[attr-defined]
    return layout


def page(tuner: Tuner, layout: Any) -> Any:
    """The page of one browser session: :data:`PAGE` around the app.

    Parameters
    ----------
    tuner
        The base config, named in the header.
    layout
        The app, from :func:`build`.

    Returns
    -------
    panel.Template
        The page, served at ``/``.
    """
    template = pn.Template(PAGE)
    base = f"preset {tuner.preset}" + (f" + {tuner.path}" if tuner.path else "")
    template.add_variable("base_config", base)
    template.add_panel("app", layout)
    return template


def serve(
    tuner: Tuner,
    port: int,
    address: str,
    attach: str | None,
    commands: str | None,
    results_root: Path,
    show: bool,
) -> Any:
    """A Bokeh server with the app at ``/``, not started (the caller starts its loop).

    Parameters
    ----------
    tuner
        The base config of the Tune tab.
    port, address
        Where to serve; the websocket accepts pages from ``127.0.0.1:PORT`` and
        ``localhost:PORT`` only.
    attach, commands, results_root
        As for :func:`build`.
    show
        Open a browser tab.

    Returns
    -------
    bokeh.server.server.Server
        The server, with the sessions' :class:`TelemetryHub` as its ``hub`` (close it on stop).
    """
    # the spinner shows until the session's document has arrived and is drawn
    pn.extension(raw_css=[CSS], notifications=False, global_loading_spinner=True)
    hub = TelemetryHub()

    def app() -> Any:
        return page(tuner, build(tuner, hub, attach, commands, results_root))

    server = pn.serve(
        {"/": app},
        port=port,
        address=address,
        websocket_origin=[f"127.0.0.1:{port}", f"localhost:{port}"],
        show=show,
        start=False,
        title="headmotion dashboard",
        verbose=False,
        # No keep-alive pings: on loopback there is no proxy to keep a websocket open for, and a
        # closed page is seen by the read loop. Bokeh's ping drops a connection whose socket has
        # closed before its handler's on_close runs, and on_close then fails an assertion: the
        # AssertionError traceback a page left early (a plain chromium --screenshot) gave.
        keep_alive_milliseconds=0,
    )
    server.hub = hub
    return server
