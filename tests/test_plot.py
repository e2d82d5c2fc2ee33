"""canest plot: an estimate from a replay's MCAP against the simulator's truth, to PNG."""
import pytest

from canest.cli import main

from conftest import ROOT


def test_plot_estimate_against_truth(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    rec = ROOT / "recordings" / "excitation_dry.log.gz"
    mc = tmp_path / "x.mcap"
    assert main(["replay", str(rec), "-c", str(ROOT / "config" / "demo-ev.toml"), "--out", str(mc),
                 "--no-signals"]) == 0
    png = tmp_path / "p" / "vx.png"
    assert main(["plot", str(mc), "-e", "vx_mps", "-e", "mass_kg", "--truth",
                 str(rec.with_name("excitation_dry.truth.csv.gz")), "--out", str(png)]) == 0
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    capsys.readouterr()
    assert main(["plot", str(mc), "-e", "no_such_estimate", "--out", str(tmp_path / "n.png")]) == 2
    assert "no_such_estimate" in capsys.readouterr().err
