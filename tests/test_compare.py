import csv
import json

import yaml

from vusnet.cli.compare import main


def _run(d, exp, metrics, max_images=None):
    (d / ".hydra").mkdir(parents=True)
    (d / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump([f"experiment={exp}"]))
    cfg = {"data": {"world": {"num_images": 200}, "train": {"source": {"max_images": max_images}}},
           "model": {"backbones": exp}, "paths": {"output_dir": str(d)}}
    (d / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
    if metrics is not None:
        (d / "metrics.json").write_text(json.dumps(metrics))


def test_compare_table_missing_and_failed(tmp_path, capsys):
    sweep = tmp_path / "sweep"
    _run(sweep / "0", "a", {"test/bbox_map": 0.5, "test/segm_map": 0.25, "test/state_match": 0.9}, 50)
    _run(sweep / "1", "b", {"test/bbox_map": 0.75}, 100)
    _run(sweep / "2", "c", None)
    text = main([str(sweep), "--table", "ablation"])
    lines = text.splitlines()
    assert lines[2] == "| a | 0.500 | 0.250 | missing | 0.900 |"
    assert lines[3] == "| b | 0.750 | missing | missing | missing |"
    assert lines[4] == "| c | failed | failed | failed | failed |"
    out = capsys.readouterr().out
    assert "model.backbones: a=a | b=b | c=c" in out
    assert "data.train.source.max_images" in out
    rows = list(csv.reader((sweep / "compare.csv").open()))
    assert rows[1][:5] == ["a", "0.500", "0.250", "missing", "0.900"]
    assert (sweep / "compare.png").stat().st_size > 1000
    size = main([str(sweep), "--table", "size"])
    assert "| a | 50 | 0.500" in size
