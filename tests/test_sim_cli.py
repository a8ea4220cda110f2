"""``tarspot simulate`` end to end: outputs, exit codes, divergence, compare mode."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from tarspot.cli.main import main
from tarspot.logs import read_flight


def run(capsys, *args: str) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as e:
        main(["-q", "simulate", *args])
    out = capsys.readouterr()
    return int(e.value.code or 0), out.out, out.err


def test_simulate_writes_log_truth_summary(tmp_path, capsys) -> None:
    log, truth, summ = tmp_path / "f.ulg", tmp_path / "truth.csv", tmp_path / "run.json"
    code, out, err = run(capsys, "--duration", "30", "--seed", "4", "--out", str(log),
                         "--truth", str(truth), "--summary", str(summ))  # fmt: skip
    assert code == 0, err
    f = read_flight(log)
    assert f.meta.autopilot == "px4" and len(f.position) > 100
    tr = pd.read_csv(truth)
    for c in ("t_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s", "roll_rad",
              "pitch_rad", "yaw_rad", "p_rad_s", "q_rad_s", "r_rad_s", "ref_north_m",
              "est_north_m", "u_s_n", "wind_n_m_s", "delta_z_m_s2"):  # fmt: skip
        assert c in tr.columns
    s = json.loads(summ.read_text())
    assert s["seed"] == 4 and s["config"]["name"] == "full"
    assert "iae_true_z_m_s" in s["metrics"] and s["versions"]["numpy"]
    assert "iae_true_x_m_s" in out
    # no overwrite without --overwrite
    code, _, err = run(capsys, "--duration", "5", "--out", str(log))
    assert code == 2 and "exists" in err


def test_divergence_exit_3_and_partial_log(tmp_path, capsys) -> None:
    log = tmp_path / "t1.bin"
    code, _, err = run(capsys, "--scenario", "nominal", "--variant", "printed", "--gains",
                       "table1", "--duration", "40", "--out", str(log))  # fmt: skip
    assert code == 3
    assert "diverged at t =" in err and "Traceback" not in err
    f = read_flight(log)
    assert 1.0 < f.duration_s < 40.0


def test_bad_scenario_file_names_the_key(tmp_path, capsys) -> None:
    p = tmp_path / "s.toml"
    p.write_text('base = "gps"\n[sensors]\ngps_noise = 2.0\n')
    code, _, err = run(capsys, "--scenario", str(p), "--out", str(tmp_path / "x.bin"))
    assert code == 2
    assert "sensors.gps_noise" in err and err.strip().count("\n") == 0
    code, _, err = run(capsys, "--trajectory", "spiral", "--out", str(tmp_path / "x.bin"))
    assert code == 2 and "spiral" in err
    code, _, err = run(capsys, "--out", str(tmp_path / "x.txt"))
    assert code == 2 and "extension" in err


def test_compare_mode_writes_md_csv_json(tmp_path, capsys) -> None:
    out = tmp_path / "cmp.md"
    code, stdout, err = run(capsys, "--compare", "--runs", "2", "--scenario", "matched",
                            "--duration", "30", "--out", str(out))  # fmt: skip
    assert code == 0, err
    assert "| IAEz |" in stdout
    for ext in (".md", ".csv", ".json"):
        assert (tmp_path / f"cmp{ext}").stat().st_size > 100
    data = json.loads((tmp_path / "cmp.json").read_text())
    assert data["runs"] == 2 and len(data["per_seed"]["bs"]) == 2
