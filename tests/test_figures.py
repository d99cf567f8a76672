"""Figures a control engineer would publish (issue 15, item 5): the comparison's (``hil/plots.py``) and the
replay's (``companion/replay/plots.py``, ``report.py``), checked on the matplotlib objects that build them."""

from __future__ import annotations

import html
import re
from html.parser import HTMLParser
from pathlib import Path
from types import SimpleNamespace

import matplotlib.pyplot as plt
import numpy as np
import pytest

from companion.metrics import compute_metrics
from companion.record import CycleRecord, EventRecord, FlightLogWriter
from companion.replay import plots as rp
from companion.replay.loader import PLOT_FIELDS, load_log
from companion.replay.report import write_report
from companion.replay.summary import summarise
from hil import plots as hp

RATE = 100.0
TRANSIENT = 30.0


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def decaying_error(t: np.ndarray, steady: float = 1.0) -> np.ndarray:
    """(N, 3) [m]: 3.8 m initially in x, decaying in ~2 s, plus a small oscillation (the steady state)."""
    e = np.zeros((len(t), 3))
    e[:, 0] = 3.8 * np.exp(-t / 2.0) + steady * 0.01 * np.sin(2.0 * t)
    e[:, 1] = steady * 0.02 * np.cos(1.3 * t)
    e[:, 2] = -1.1 * np.exp(-t / 1.5) + steady * 0.005 * np.sin(5.0 * t)
    return e


def lockstep_arrays(duration_s: float = 40.0, compensated: bool = True, seed: int = 0) -> dict[str, np.ndarray]:
    """The arrays of a lockstep `RunResult` (made up, the shapes and units of the real ones)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 1.0 / RATE)
    xi_d = np.stack([np.cos(t / 5), np.sin(t / 5), 2.0 + 0.1 * t / duration_s], axis=1)
    err = decaying_error(t)
    mu_c = 0.3 * np.stack([np.sin(t / (k + 1)) for k in range(7)], axis=1)
    mu_ref = mu_c + (0.2 * np.sign(np.sin(20 * t))[:, None] if compensated else 0.0)
    return {
        "t": t,
        "xi_d": xi_d,
        "xi": xi_d - err,
        "xi_true": xi_d - err,
        "xi_tilde": err,
        "xi_tilde_true": err,
        "mu_c": mu_c,
        "mu_ref": mu_ref,
        "mu": mu_ref + 0.01 * rng.standard_normal(mu_ref.shape),
    }


def fake_run(compensator: str, seed: int, ise_scale: float, duration_s: float = 40.0) -> SimpleNamespace:
    """A stand-in for `hil.lockstep.RunResult`: arrays, experiment and true metrics, the steady-state ISE scaled
    by ``ise_scale``."""
    a = lockstep_arrays(duration_s, compensated=compensator != "kinematic", seed=seed)
    a["xi_tilde_true"] = decaying_error(a["t"], np.sqrt(ise_scale * (1.0 + 0.2 * seed)))
    m = compute_metrics(a["t"], a["xi_tilde_true"], a["mu_ref"], TRANSIENT)
    exp = SimpleNamespace(compensator=compensator, seed=seed, transient_s=TRANSIENT)
    return SimpleNamespace(arrays=a, experiment=exp, metrics={"true": m, "measured": m})


def fake_runs(n_seeds: int) -> dict[str, list[SimpleNamespace]]:
    scales = {"kinematic": 1.0, "inverse_dynamics": 0.1, "smc": 0.02, "lsmc": 0.01}
    return {f"{c}[default]": [fake_run(c, s, k) for s in range(n_seeds)] for c, k in scales.items()}


def line(ax, label_start: str):
    """The line of ``ax`` whose label starts with ``label_start``."""
    found = [ln for ln in ax.get_lines() if ln.get_label().startswith(label_start)]
    assert len(found) == 1, [ln.get_label() for ln in ax.get_lines()]
    return found[0]


def texts(ax) -> list[str]:
    return [t.get_text() for t in ax.texts]


# --------------------------------------------------------------------------- the end of the transient


def test_transient_line_is_labelled_with_its_time():
    a = lockstep_arrays()
    fig = hp.figure_errors(a, "errors", TRANSIENT)
    ax_all, ax_post = fig.axes[:2]
    assert [ln.get_xdata()[0] for ln in ax_all.get_lines() if ln.get_linestyle() == ":"] == [TRANSIENT]
    assert any("end of transient, t = 30 s" in s for s in texts(ax_all)), texts(ax_all)
    assert "30 s of tracking" in ax_post.get_title()


def test_transient_of_a_flight_log_says_when_and_after_how_much_tracking():
    """A runtime log tracks from t0 > 0: the line is at t0 + transient, labelled with both."""
    a = lockstep_arrays()
    t0 = 6.0
    c = {"t": a["t"] + t0, "xi_tilde": a["xi_tilde"]}
    s = {"tracking": {"start_s": t0}, "transient_s": TRANSIENT}
    fig = rp.figure_errors(c, s, "errors")
    ax_all = fig.axes[0]
    label = " ".join(texts(ax_all))
    assert "end of transient, t = 36 s" in label and "after 30 s of tracking" in label
    assert [ln.get_xdata()[0] for ln in ax_all.get_lines() if ln.get_linestyle() == ":"] == [t0 + TRANSIENT]


# --------------------------------------------------------------------------- the steady state


def test_steady_state_panel_is_scaled_by_the_data_after_the_transient():
    a = lockstep_arrays()
    fig = hp.figure_errors(a, "errors", TRANSIENT)
    ax_all, ax_post = fig.axes[:2]
    post = a["xi_tilde_true"][a["t"] >= TRANSIENT]
    lo, hi = ax_post.get_ylim()
    assert lo <= post.min() and hi >= post.max()
    assert hi - lo <= 1.5 * (post.max() - post.min())  # the steady state fills the panel...
    assert ax_all.get_ylim()[1] > 3.8  # ...while the whole run still shows the initial 3.8 m
    assert ax_post.get_xlim()[0] == pytest.approx(TRANSIENT)
    assert max(abs(lo), abs(hi)) < 0.1


def test_steady_state_panel_of_a_run_shorter_than_the_transient_says_so():
    a = lockstep_arrays(duration_s=10.0)
    fig = hp.figure_errors(a, "errors", TRANSIENT)
    assert any("no tracking after the transient" in s for s in texts(fig.axes[1]))
    assert not [ln for ln in fig.axes[0].get_lines() if ln.get_linestyle() == ":"]  # no line past the data
    fig = hp.figure_ise(
        {k: [fake_run(k.split("[")[0], 0, 1.0, duration_s=10.0)] for k in ("kinematic[default]", "lsmc[default]")}
    )
    assert [t.get_text() for t in fig.axes[1].texts] == ["no tracking after the transient"]  # not bars of height 0


# --------------------------------------------------------------------------- commanded and applied


@pytest.mark.parametrize("channels", [range(4), range(4, 7)])
def test_commanded_is_drawn_distinguishably_on_top_of_applied(channels):
    a = lockstep_arrays()
    fig = rp.figure_signals(a["t"], a["mu_c"], a["mu_ref"], channels, "signals", mu=a["mu"])
    for ax in fig.axes:
        mu_c, mu_ref, mu = line(ax, "mu_c"), line(ax, "mu_ref"), line(ax, "mu,")
        assert mu_c.get_linestyle() == "--" and mu_ref.get_linestyle() == "-"
        assert mu_c.get_zorder() > mu_ref.get_zorder() > mu.get_zorder()
        assert len({str(ln.get_color()) for ln in (mu_c, mu_ref, mu)}) == 3
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any("commanded" in s for s in legend) and any("applied" in s for s in legend)


def test_identical_commanded_and_applied_say_so():
    """The kinematic controller applies its command as is: the legend says mu_ref = mu_c."""
    a = lockstep_arrays(compensated=False)
    fig = rp.figure_signals(a["t"], a["mu_c"], a["mu_ref"], range(4), "signals")
    assert "= mu_c" in line(fig.axes[0], "mu_ref").get_label()
    a = lockstep_arrays(compensated=True)
    fig = rp.figure_signals(a["t"], a["mu_c"], a["mu_ref"], range(4), "signals")
    assert "= mu_c" not in line(fig.axes[0], "mu_ref").get_label()


# --------------------------------------------------------------------------- ISE bars


def test_ise_axis_is_log_when_bars_differ_by_more_than_the_ratio():
    below = [1.0, 1.0 / (0.9 * rp.LOG_RATIO)]
    above = [1.0, 1.0 / (1.1 * rp.LOG_RATIO)]
    fig = rp.figure_ise_bars(["a", "b"], below, above, "ISE", TRANSIENT)
    assert [ax.get_yscale() for ax in fig.axes] == ["linear", "log"]
    assert "log" in fig.axes[1].get_ylabel() and "[m² s]" in fig.axes[0].get_ylabel()
    lo, hi = fig.axes[1].get_ylim()
    assert lo < min(above) and hi > max(above)  # every bar visible


def test_figure_18_of_a_comparison_puts_small_ise_on_a_log_axis():
    fig = hp.figure_ise(fake_runs(1))
    whole, post = fig.axes[:2]
    assert post.get_yscale() == "log"  # SMC and LSMC ~1/100 of the kinematic: visible
    assert whole.get_yscale() == "linear"  # the initial error dominates every whole-run ISE alike
    values = [float(t.get_text()) for t in post.texts]  # each bar carries its value
    assert len(values) == 4 and values[0] / values[-1] > 50


def errorbars(ax) -> list:
    return [c.errorbar for c in ax.containers if hasattr(c, "errorbar")]


def test_seed_spread_only_with_more_than_one_seed():
    fig = hp.figure_ise(fake_runs(1))
    assert all(e is None for ax in fig.axes for e in errorbars(ax))
    assert "std" not in fig.get_suptitle()
    fig = hp.figure_ise(fake_runs(3))
    assert all(e is not None for ax in fig.axes for e in errorbars(ax)) and len(errorbars(fig.axes[1])) == 1
    assert "mean ± std over 3 seeds" in fig.get_suptitle()


def test_per_axis_ise_of_a_log_is_log_when_the_transient_dominates():
    m = compute_metrics(*(lambda a: (a["t"], a["xi_tilde"], a["mu_ref"]))(lockstep_arrays()), TRANSIENT).to_dict()
    fig = rp.figure_ise_axes({"metrics": m, "transient_s": TRANSIENT}, "ISE per axis")
    assert fig.axes[0].get_yscale() == "log"
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend == ["whole run", "after 30 s of tracking"]


def test_write_figures_writes_the_papers_figures(tmp_path):
    paths = hp.write_figures(fake_runs(2), tmp_path)
    names = sorted(p.name for p in paths)
    assert len(names) == 17 and names[0] == "fig08_trajectory_kinematic_default.png" and names[-1] == "fig18_ise.png"
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)


# --------------------------------------------------------------------------- the HTML report


class Tables(HTMLParser):
    """The ``<table>``s of a page as lists of rows of cell texts (header row first)."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: list[list[list[str]]] = []
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.tables[-1][-1].append("".join(self._cell))
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def flight_log(path: Path) -> Path:
    """A runtime-style log: 2 s ready, 40 s tracking (the made-up error), loop timing 1/2/3 ms."""
    a = lockstep_arrays()
    nan3, nan7, n_ready = np.full(3, np.nan), np.full(7, np.nan), 200
    cfg = {"control": {"compensator": "lsmc", "preset": "default", "rate_hz": RATE}}
    timing = {"lateness_s": 1e-3, "compute_s": 2e-3, "io_s": 3e-3}
    with FlightLogWriter(path, blocking=True, fsync=False, config=cfg, metadata={"source": "runtime"}) as w:
        for k in range(n_ready + len(a["t"])):
            j = k - n_ready
            if j == 0:
                w.write_event(EventRecord(k / RATE, "state", "tracking", "offboard, armed, in air"))
            tracking = j >= 0

            def pick(key: str, idle: np.ndarray, j: int = j, tracking: bool = tracking) -> np.ndarray:
                return a[key][j] if tracking else idle

            w.write_cycle(
                CycleRecord(
                    k,
                    k / RATE,
                    "tracking" if tracking else "ready",
                    "track" if tracking else "",
                    xi_d=pick("xi_d", nan3),
                    xi_d_dot=nan3,
                    xi=pick("xi", a["xi"][0]),
                    xi_tilde=pick("xi_tilde", nan3),
                    q=np.zeros(7),
                    mu=pick("mu", np.zeros(7)),
                    mu_c=pick("mu_c", nan7),
                    mu_ref=pick("mu_ref", np.zeros(7)),
                    **timing,
                )
            )
    return path


def test_html_report_says_each_thing_once_with_units(tmp_path):
    log = flight_log(tmp_path / "flight.mcap")
    rl = load_log(log, PLOT_FIELDS)
    s = summarise(rl, TRANSIENT)
    figures = [(name, rp.png_bytes(build())) for name, build in rp.log_figures(rl, s)]
    page = write_report(tmp_path / "r.html", [s], [figures]).read_text()

    assert "<pre>" not in page  # the text summary is not printed beside the tables that say the same
    assert page.count(html.escape(str(log))) == 1
    assert page.count(f"{s['metrics']['ise_total']:.4f}") == 1
    assert page.count(f"{s['metrics']['rms_post']:.4f}") == 1

    tables = Tables()
    tables.feed(page)
    by_first = {t[0][0]: t for t in tables.tables}
    timing = by_first["loop timing"]
    assert [h.endswith("[ms]") for h in timing[0][1:]] == [True, True, True]
    assert not any(row[0].endswith("_s") for row in timing[1:])
    rows = {row[0].split()[0]: row[1:] for row in timing[1:]}
    assert rows["lateness"][0] == "1.000" and rows["compute"][0] == "2.000" and rows["io"][0] == "3.000"
    for name in ("run", "effort"):  # every quantity carries its unit
        head = by_first[name][0][1:]
        assert all(re.search(r"\[.+\]", h) for h in head), head
    run = {row[0]: row[1] for row in by_first["quantity"][1:]}
    assert run["tracking from t [s]"] == "2.00" and run["transient [s of tracking]"] == "30"
    counts = ("file", "source", "controller", "start (UTC)", "cycles", "gaps", "cycles dropped")
    assert all(re.search(r"\[.+\]", k) for k in run if not k.startswith(counts)), run


def test_html_report_captions_each_figure_once(tmp_path):
    log = flight_log(tmp_path / "flight.mcap")
    s = summarise(load_log(log, PLOT_FIELDS), TRANSIENT)
    png = rp.png_bytes(plt.figure())
    kinds = ("trajectory", "errors", "control", "joints", "ise")
    rerun = {"traces": [("flown", s["metrics"])], "figures": [("f_rerun_errors", png), ("f_rerun_ise", png)]}
    page = write_report(
        tmp_path / "r.html", [s, s], [[(f"f_{k}", png) for k in kinds]] * 2, [("compare_ise", png)], rerun
    ).read_text()
    captions = re.findall(r"<figcaption>(.*?)</figcaption>", page)
    assert len(captions) == 13 and len(set(captions)) == 8  # 5 per log (the same kinds twice), 3 across
    assert "<pre>" not in page
