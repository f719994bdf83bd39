"""``python -m tenext.evaluate`` through ``main(argv)``: metrics, JSON, PR picture, and errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from tenext.data.synthetic import Sensor, write_scan
from tenext.evaluate import main


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("sim")
    for seed in (2000, 2001):
        write_scan(d, seed, Sensor(beams=32, columns=512))
    return d


def test_geometric_baseline_report(sim_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out, png = tmp_path / "m.json", tmp_path / "pr.png"
    rc = main(["--model", "geometric", str(sim_dir), "--label-map", "synthetic", "--per-scan", "--json", str(out),
               "--pr-curve", str(png)])
    assert rc == 0
    res = json.loads(out.read_text())
    for key in ("f1", "accuracy", "precision", "tpr", "tnr", "miou", "auc_pr", "threshold"):
        assert 0.0 <= res[key] <= 1.0
    assert res["scans"] == 2 and len(res["per_scan"]) == 2
    assert res["tp"] + res["fp"] + res["tn"] + res["fn"] == sum(r["points"] for r in res["per_scan"])
    assert 2 * res["tp"] / (2 * res["tp"] + res["fp"] + res["fn"]) == pytest.approx(res["f1"])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "F1" in capsys.readouterr().out


def test_errors_are_one_line_with_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--model", "geometric", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing: no such file or folder" in err[0]
    bad = tmp_path / "ck.pt"
    bad.write_bytes(b"not a checkpoint")
    (tmp_path / "scan").mkdir()
    write_scan(tmp_path / "scan", 1, Sensor(beams=8, columns=64))
    assert main(["--weights", str(bad), str(tmp_path / "scan")]) == 2
    assert "ck.pt: corrupted" in capsys.readouterr().err
