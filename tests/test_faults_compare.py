"""vusnet-compare: a run with a corrupt file is one row marked ``unreadable`` (file and reason listed);
every other run prints as usual."""

from __future__ import annotations

import csv
import json

import yaml

from vusnet.cli.compare import compare


def _run(d, exp, metrics):
    (d / ".hydra").mkdir(parents=True)
    (d / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump([f"experiment={exp}"]))
    (d / ".hydra" / "config.yaml").write_text(yaml.safe_dump({"model": {"backbones": exp}}))
    (d / "metrics.json").write_text(json.dumps(metrics))
    (d / "status.json").write_text(json.dumps({"status": "completed"}))


def test_corrupt_metrics_config_and_status_each_make_one_unreadable_row(tmp_path, capsys):
    sweep = tmp_path / "sweep"
    good = {"test/bbox_max_iou": 0.5, "test/segm_max_iou": 0.25}
    for k, exp in enumerate("abcde"):
        _run(sweep / str(k), exp, good)
    metrics = sweep / "1" / "metrics.json"
    metrics.write_text(metrics.read_text()[:10])  # cut short by a full disk
    config = sweep / "2" / ".hydra" / "config.yaml"
    config.write_text("model: {backbones: [unclosed\n")
    status = sweep / "3" / "status.json"
    status.write_text('{"status": "comp')
    (sweep / "4" / "metrics.json").write_text("[1, 2]")  # valid JSON, not a metrics mapping

    text = compare([str(sweep), "--table", "comparison"])
    lines = text.splitlines()
    assert lines[2] == "| a | 0.500 | 0.250 |"
    assert lines[3:] == [f"| {n} | unreadable | unreadable |" for n in "bcde"]
    out = capsys.readouterr().out
    assert f"unreadable ({metrics}: JSONDecodeError:" in out
    assert f"unreadable ({config}: " in out and ("ScannerError" in out or "ParserError" in out)
    assert f"unreadable ({status}: JSONDecodeError:" in out
    assert f"{sweep / '4' / 'metrics.json'}: ValueError: expected a mapping, got list" in out
    rows = list(csv.reader((sweep / "compare.csv").open()))
    assert [r[-2] for r in rows[1:]] == ["completed"] + ["unreadable"] * 4
    assert rows[1][1:3] == ["0.500", "0.250"]
