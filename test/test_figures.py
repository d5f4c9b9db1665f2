"""Report-ready pictures: formats by suffix, --dpi, axis labels with units, legends, warnings."""

import re

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg", force=True)
from matplotlib.figure import Figure  # noqa: E402

from crank_sim.cli import main  # noqa: E402
from crank_sim.studies.common import DEFAULT_DPI  # noqa: E402

UNIT = re.compile(r"\[[^\]]+\]")


@pytest.fixture
def saved(monkeypatch):
    """Every figure written through savefig, inspected after drawing: (path, summary)."""
    out = []
    original = Figure.savefig

    def spy(self, fname, *args, **kwargs):
        original(self, fname, *args, **kwargs)
        out.append((str(fname), describe(self), kwargs.get("dpi")))

    monkeypatch.setattr(Figure, "savefig", spy)
    return out


def describe(fig):
    """Per axes: its labels, whether its tick labels show, and its legend texts."""
    axes = []
    for ax in fig.axes:
        legend = ax.get_legend()
        axes.append({
            "colorbar": ax.get_label() == "<colorbar>",
            "xlabel": ax.get_xlabel(), "ylabel": ax.get_ylabel(),
            "xticks": any(t.get_visible() and t.get_text() for t in ax.get_xticklabels()),
            "yticks": any(t.get_visible() and t.get_text() for t in ax.get_yticklabels()),
            "legend": [t.get_text() for t in legend.get_texts()] if legend else [],
        })
    return axes


def check_labels(axes):
    """Every axis with visible tick labels names a quantity and a unit; µm, never um."""
    problems = []
    for i, ax in enumerate(axes):
        for which in ("x", "y"):
            label = ax[f"{which}label"]
            if re.search(r"\bum\b", label):
                problems.append(f"axes {i} {which}: 'um' in {label!r}")
            if not ax[f"{which}ticks"]:
                continue
            if not label or not UNIT.search(label) or len(UNIT.sub("", label).strip()) < 3:
                problems.append(f"axes {i} {which}: {label!r}")
    return problems


def png_width(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(data[16:20], "big")


def test_formats_by_suffix_and_dpi(tmp_path, saved):
    for dpi in (75, 150):
        assert main(["campbell", "--out", str(tmp_path / f"c{dpi}.png"), "--dpi", str(dpi),
                     "--orders", "4,8"]) == 0
    assert saved[0][2] == 75 and saved[1][2] == 150
    ratio = png_width(tmp_path / "c150.png") / png_width(tmp_path / "c75.png")
    assert ratio == pytest.approx(2.0, rel=0.03)
    assert main(["campbell", "--out", str(tmp_path / "c.png"), "--orders", "4,8"]) == 0
    assert saved[-1][2] == DEFAULT_DPI == 150
    assert main(["campbell", "--out", str(tmp_path / "c.svg"), "--orders", "4,8"]) == 0
    text = (tmp_path / "c.svg").read_text()
    assert text.lstrip().startswith("<?xml") and "<svg" in text
    assert main(["campbell", "--out", str(tmp_path / "c.pdf"), "--orders", "4,8"]) == 0
    assert (tmp_path / "c.pdf").read_bytes()[:5] == b"%PDF-"


def test_bad_picture_suffix_and_dpi_are_one_line_errors(tmp_path, capsys):
    assert main(["campbell", "--out", str(tmp_path / "c.jpg")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("crank_sim: error:") and ".png or .svg or .pdf" in err
    assert main(["campbell", "--out", str(tmp_path / "c.png"), "--dpi", "0"]) == 2
    assert "--dpi" in capsys.readouterr().err


def test_campbell_axes_and_legend(tmp_path, saved):
    assert main(["campbell", "--out", str(tmp_path / "c.png")]) == 0
    (_, axes, _), = saved
    assert not check_labels(axes)
    legend = " | ".join(axes[0]["legend"])
    for text in ("natural frequency, torsional", "engine order k", "half order",
                 "crossing, integer order", "crossing, half order", "below the speed range"):
        assert text in legend, legend


def test_waterfall_axes_legend_and_single_bin_warning(tmp_path, saved, capsys):
    out = tmp_path / "w.svg"
    assert main(["waterfall", "--out", str(out), "--sweep", "2000:3500", "--duration", "2",
                 "--fs", "5000"]) == 0
    assert out.exists() and "single speed bin" not in capsys.readouterr().err
    (_, axes, _), = saved
    assert not check_labels(axes)
    plots = [a for a in axes if not a["colorbar"]]
    assert all("60 f_n / rpm" in " ".join(a["legend"]) for a in plots)
    assert main(["waterfall", "--out", str(tmp_path / "w1.png"), "--sweep", "3000:3001",
                 "--duration", "1.5", "--fs", "5000"]) == 0
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "warning" in ln]
    assert len(lines) == 1 and "single speed bin" in lines[0]


def test_tune_damper_and_faults_axes(tmp_path, saved):
    assert main(["tune-damper", "--rpm-range", "2000:6000", "--out", str(tmp_path / "t.yaml"),
                 "--plot", str(tmp_path / "t.pdf")]) == 0
    assert main(["study", "faults", "--out", str(tmp_path / "f"), "--format", "svg",
                 "--dpi", "100"]) == 0
    assert (tmp_path / "t.pdf").exists() and (tmp_path / "f" / "faults.svg").exists()
    assert not (tmp_path / "f" / "faults.png").exists()
    assert [s[2] for s in saved] == [DEFAULT_DPI, 100]
    for path, axes, _ in saved:
        assert not check_labels(axes), path
    tune_units = " ".join(a["ylabel"] for a in saved[0][1])
    assert "µm" in tune_units and "mrad" in tune_units


def test_paper_figure_axes(tmp_path, saved):
    assert main(["study", "paper", "--out", str(tmp_path), "--rpm", "3000", "--duration", "1",
                 "--fs", "5000", "--format", "pdf"]) == 0
    assert (tmp_path / "paper_coupled.pdf").exists()
    assert len(saved) == 3  # uncoupled, uncoupled with matched k_thth, coupled
    for path, axes, _ in saved:
        assert not check_labels(axes), (path, check_labels(axes))


def test_live_plot_axes(tmp_path, saved):
    pytest.importorskip("rclpy")
    from crank_sim.nodes.live_plot import Figure as LiveFigure
    from crank_sim.studies.common import pyplot, save_figure

    class Data:  # what LiveData offers, with made-up signals
        spectra = {"angular": (("f_hz", "phi_L"), np.column_stack([np.arange(100.0),
                                                                  np.ones(100)])),
                   "transverse": (("f_hz", "u_t1"), np.column_stack([np.arange(100.0),
                                                                    np.ones(100)]))}

        def stream(self, key):
            t = np.arange(200) / 2e4
            if key == "angular":
                return ("t", "phi_L", "phi_P"), np.column_stack([t, np.sin(t), np.cos(t)])
            return ("t", "u_t1"), np.column_stack([t, 1e-6 * np.sin(t)])

    fig = LiveFigure(pyplot())
    fig.draw(Data())
    save_figure(fig.fig, tmp_path / "live.png")
    (_, axes, _), = saved
    assert not check_labels(axes)
    assert "µm" in axes[1]["ylabel"] and "mrad" in axes[0]["ylabel"]
