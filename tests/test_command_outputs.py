"""Every file a command writes, read back by the reader a user would use (csv, numpy, json,
matplotlib's PNG reader), and compared with what the command meant to write."""

from __future__ import annotations

import csv
import json

import numpy as np
from matplotlib.image import imread

from fesloop import cli
from fesloop.leg import load_subject, read_trial, simulate

TRIAL = "trials/example_alternation.csv"


def test_simulate_writes_angles_a_csv_reader_reads(tmp_path, capsys):
    out, plot, summary = tmp_path / "S.csv", tmp_path / "S.png", tmp_path / "R.json"
    status = cli.main(["simulate", "--trial", TRIAL, "--out", str(out), "--plot", str(plot), "--json", str(summary)])
    assert status == 0, capsys.readouterr().err
    expected = simulate(load_subject("default"), read_trial(TRIAL))

    with out.open(newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0]) == ["time", "hip_angle", "knee_angle"]
    assert len(rows) == expected.time.size
    for column, values in (("time", expected.time), ("hip_angle", expected.hip_angle),
                           ("knee_angle", expected.knee_angle)):
        # every cell is a plain decimal number, exactly the float that was simulated
        np.testing.assert_array_equal([float(row[column]) for row in rows], values)

    table = np.genfromtxt(out, delimiter=",", names=True)
    assert not np.isnan(table["knee_angle"]).any()
    np.testing.assert_array_equal(table["knee_angle"], expected.knee_angle)
    # and it is a trial file fesloop itself reads
    np.testing.assert_array_equal(read_trial(out).hip_angle, expected.hip_angle)

    written = json.loads(summary.read_text(encoding="utf-8"))
    knee_rms = np.degrees(np.sqrt(np.mean((expected.knee_angle - read_trial(TRIAL).knee_angle) ** 2)))
    assert written["samples"] == expected.time.size
    assert abs(written["rms_deg"]["knee"] - knee_rms) < 1e-9

    image = imread(plot)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    assert image[..., :3].std() > 0.01, "the figure is blank"
