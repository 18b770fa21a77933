import csv
import json

import yaml

from vusnet.cli.compare import compare


def _run(d, exp, metrics, max_images=None):
    (d / ".hydra").mkdir(parents=True)
    (d / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump([f"experiment={exp}"]))
    cfg = {
        "data": {"world": {"num_images": 200}, "train": {"source": {"max_images": max_images}}},
        "model": {"backbones": exp},
        "paths": {"output_dir": str(d)},
    }
    (d / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
    if metrics is not None:
        (d / "metrics.json").write_text(json.dumps(metrics))


def test_compare_table_missing_and_failed(tmp_path, capsys):
    sweep = tmp_path / "sweep"
    _run(
        sweep / "0",
        "a",
        {
            "test/bbox_map": 0.5,
            "test/segm_map": 0.25,
            "test/state_match": 0.9,
            "test/state_match_all_closed": 0.875,
            "test/gtbox_state_auc": 0.625,
        },
        50,
    )
    _run(sweep / "1", "b", {"test/bbox_map": 0.75}, 100)
    _run(sweep / "2", "c", None)
    text = compare([str(sweep), "--table", "ablation"])
    lines = text.splitlines()
    assert lines[0].endswith(
        "| State Desc. | State all-closed | State F1 | Part IoU, GT boxes | Part IoU, whole car | State AUC, GT boxes"
        " | Uncommon AUC, GT boxes | VHI Detection | VHI Semantics |"
    )
    assert lines[2] == (
        "| a | 0.500 | 0.250 | missing | 0.900 | 0.875 | missing | missing | missing | 0.625 | missing"
        " | missing | missing |"
    )
    assert lines[3] == "| b | 0.750 |" + " missing |" * 11
    assert lines[4] == "| c |" + " failed |" * 12
    out = capsys.readouterr().out
    assert "model.backbones: a=a | b=b | c=c" in out
    assert "data.train.source.max_images" in out
    rows = list(csv.reader((sweep / "compare.csv").open()))
    assert rows[1][:5] == ["a", "0.500", "0.250", "missing", "0.900"]
    assert (sweep / "compare.png").stat().st_size > 1000
    size = compare([str(sweep), "--table", "size"])
    assert "| a | 50 | 0.500" in size


def test_compare_vhi_table_as_the_paper_prints_it(tmp_path):
    """The VHI comparison: tasks as rows, the Faster-RCNN baseline before ours, from paper.table vhi."""
    sweep = tmp_path / "sweep"
    _paper_run(sweep / "0", "vhi_cpu", "vhi", "Ours", {"test/vhi_det_map": 0.678, "test/vhi_desc_map": 0.562})
    _paper_run(sweep / "1", "vhi_faster_rcnn", "vhi", "Faster-RCNN", {"test/vhi_det_map": 0.634})
    lines = compare([str(sweep)]).splitlines()
    assert lines[0] == "| Tasks | Faster-RCNN | Ours |"
    assert "| VHI Detection (mAP) | 0.634 | 0.678 |" in lines
    assert "| VHI Description (mAP) | missing | 0.562 |" in lines


def _paper_run(d, exp, table, row, metrics, status=None):
    _run(d, exp, metrics)
    cfg = yaml.safe_load((d / ".hydra" / "config.yaml").read_text())
    cfg["paper"] = {"table": table, "row": row}
    (d / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
    if status is not None:
        (d / "status.json").write_text(json.dumps(status))


def test_compare_paper_tables_layout_and_incomplete_runs(tmp_path, capsys):
    """The structure table as the paper prints it (tasks x runs, its column order), from the runs'
    paper.table/paper.row; a killed run is incomplete, a failed one failed with its error."""
    sweep = tmp_path / "sweep"
    _paper_run(
        sweep / "0",
        "struct_two_frozen",
        "structure",
        "T. B. Frozen",
        {
            "test/bbox_map": 0.7,
            "test/segm_map": 0.5,
            "test/part_map": 0.25,
            "test/state_match": 0.875,
            "test/state_match_all_closed": 0.8125,
            "test/state_f1": 0.25,
        },
    )
    _paper_run(
        sweep / "1", "struct_single_trainable", "structure", "S. B. Retrained", None, {"status": "running", "pid": 1}
    )
    _paper_run(
        sweep / "2",
        "struct_single_frozen",
        "structure",
        "S. B. Frozen",
        None,
        {"status": "failed", "error": "RuntimeError: out of memory"},
    )
    lines = compare([str(sweep)]).splitlines()
    assert lines[0] == "| Tasks | S. B. Retrained | S. B. Frozen | T. B. Frozen |"
    assert lines[2] == "| Detection (mAP) | incomplete | failed | 0.700 |"
    assert lines[5] == "| State Description | incomplete | failed | 0.875 |"
    assert lines[6] == "| State all-closed | incomplete | failed | 0.812 |"
    assert lines[7] == "| State F1 | incomplete | failed | 0.250 |"
    out = capsys.readouterr().out
    assert out.startswith("table: structure")
    assert "S. B. Frozen: failed (RuntimeError: out of memory)" in out
    rows = list(csv.reader((sweep / "compare.csv").open()))
    assert rows[0][0] == "Tasks" and [r[0] for r in rows[1:]] == ["S. B. Retrained", "S. B. Frozen", "T. B. Frozen"]
    assert [r[-2] for r in rows[1:]] == ["incomplete", "failed", "completed"]


def test_compare_comparison_table_rows_in_the_papers_order(tmp_path):
    sweep = tmp_path / "sweep"
    _paper_run(
        sweep / "0",
        "cmp_ours_ours",
        "comparison",
        "Our Network + Our Data",
        {"test/bbox_max_iou": 0.862, "test/segm_max_iou": 0.815},
    )
    _paper_run(
        sweep / "1", "cmp_maskrcnn_existing", "comparison", "Mask-RCNN + Existing Data", {"test/bbox_max_iou": 0.751}
    )
    lines = compare([str(sweep)]).splitlines()
    assert lines[0] == "| Methods | 2D Det. (IoU) | Ins. Seg. (IoU) |"
    assert lines[2:] == [
        "| Mask-RCNN + Existing Data | 0.751 | missing |",
        "| Our Network + Our Data | 0.862 | 0.815 |",
    ]


def _seed_run(d, exp, seed, metrics, status=None, lr=0.002):
    """A sweep job of ``experiment=exp seed=S``: the seed is in its overrides and its config."""
    (d / ".hydra").mkdir(parents=True)
    (d / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump([f"experiment={exp}", f"seed={seed}"]))
    cfg = {
        "seed": seed,
        "data": {"seed": seed, "world": {"num_images": 200}},
        "model": {"lr": lr},
        "paths": {"output_dir": str(d)},
    }
    (d / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
    if metrics is not None:
        (d / "metrics.json").write_text(json.dumps(metrics))
    if status is not None:
        (d / "status.json").write_text(json.dumps(status))


def test_runs_differing_only_by_seed_share_a_row_with_mean_std_and_n(tmp_path, capsys):
    sweep = tmp_path / "sweep"
    # envmap_off over 3 seeds: bbox 0.5, 0.6, 0.7 -> mean 0.6, sample std 0.1; segm only in two -> n=2
    _seed_run(sweep / "0", "envmap_off", 0, {"test/bbox_map": 0.5, "test/segm_map": 0.2})
    _seed_run(sweep / "1", "envmap_off", 1, {"test/bbox_map": 0.6})
    _seed_run(sweep / "2", "envmap_off", 2, {"test/bbox_map": 0.7, "test/segm_map": 0.3})
    # envmap_on over 2 seeds, one of them failed: n=1, std 0
    _seed_run(sweep / "3", "envmap_on", 0, {"test/bbox_map": 0.8})
    _seed_run(sweep / "4", "envmap_on", 1, None, {"status": "failed", "error": "RuntimeError: boom"})
    # same experiment, another learning rate: not a seed of the first row
    _seed_run(sweep / "5", "envmap_off", 0, {"test/bbox_map": 0.1}, lr=0.02)
    lines = compare([str(sweep), "--metrics", "test/bbox_map,test/segm_map"]).splitlines()
    assert lines[0] == "| Fine-Grained Vehicle Perception | test/bbox_map | test/segm_map |"
    rows = {line.split(" | ")[0][2:]: line for line in lines[2:]}
    assert len(rows) == 3
    off = next(v for k, v in rows.items() if k.startswith("envmap_off") and "lr" not in k)
    assert off.endswith("| 0.600 ± 0.100 (n=3) | 0.250 ± 0.071 (n=2) |")
    assert rows["envmap_on"] == "| envmap_on | 0.800 ± 0.000 (n=1) | missing |"
    other_lr = next(v for k, v in rows.items() if k.startswith("envmap_off") and v != off)
    assert other_lr.endswith("| 0.100 | missing |")  # a single run: a plain value
    out = capsys.readouterr().out
    assert "envmap_on: seeds 0, 1; 1 of 2 completed" in out
    assert "seeds 0, 1, 2; 3 of 3 completed" in out
    csv_rows = list(csv.reader((sweep / "compare.csv").open()))
    assert len(csv_rows) == 4 and any("0.600 ± 0.100 (n=3)" in r for r in csv_rows)
    assert (sweep / "compare.png").stat().st_size > 1000
    # --per-seed: one row per run again
    lines = compare([str(sweep), "--metrics", "test/bbox_map", "--per-seed"]).splitlines()
    assert len(lines) == 2 + 6 and "| 0.500 |" in "\n".join(lines)


def test_a_seed_row_of_which_no_run_completed_keeps_the_state(tmp_path):
    sweep = tmp_path / "sweep"
    _seed_run(sweep / "0", "size_5k", 0, None, {"status": "failed", "error": "x"})
    _seed_run(sweep / "1", "size_5k", 1, None, {"status": "failed", "error": "y"})
    lines = compare([str(sweep), "--metrics", "test/bbox_map"]).splitlines()
    assert lines[2:] == ["| size_5k | failed |"]
