"""SIGTERM / SIGINT: real signals to real processes. Workers stop with their parent, temp folders go,
synth leaves a marked partial folder its rerun names, a training fit stops with last.ckpt and status
interrupted."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from vusnet import signals
from vusnet.checkpoints import RESUME_KEYS, read_checkpoint

REPO = Path(__file__).resolve().parents[1]


def _tagged_processes(tag: str) -> list[int]:
    """Pids of live processes whose environment holds ``VUSNET_FAULT_TAG=tag`` (zombies excluded)."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            tagged = f"VUSNET_FAULT_TAG={tag}".encode() in (d / "environ").read_bytes().split(b"\0")
            if tagged and (d / "stat").read_text().split(")")[-1].split()[0] != "Z":
                found.append(int(d.name))
        except OSError:
            continue
    return found


def _no_orphans(tag: str, wait: float = 10.0) -> list[int]:
    deadline = time.time() + wait
    left = _tagged_processes(tag)
    while left and time.time() < deadline:
        time.sleep(0.2)
        left = _tagged_processes(tag)
    return left


def _start(module: str, args: list[str], outputs: Path, tag: str) -> subprocess.Popen:
    env = dict(os.environ, VUSNET_OUTPUTS=str(outputs), VUSNET_FAULT_TAG=tag, PYTHONUNBUFFERED="1")
    env.pop("VUSNET_JOB_ARGV", None)
    return subprocess.Popen(
        [sys.executable, "-m", module, *args], cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )


def _wait_for(predicate, proc: subprocess.Popen, timeout: float) -> bool:
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        if predicate():
            return True
        time.sleep(0.05)
    return False


# ------------------------------------------------------------------------------------------- in process
def test_handled_turns_sigterm_into_exit_143_after_finally_blocks():
    ran = []
    with pytest.raises(SystemExit) as ei, signals.handled():
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)  # the handler raises before this ends
        finally:
            ran.append("cleanup")
    assert ei.value.code == 143 and ran == ["cleanup"]
    assert signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None) or not isinstance(
        signal.getsignal(signal.SIGTERM), signals._Handler
    )


def test_a_wrapping_handler_gets_the_first_signal_the_second_raises():
    """While Lightning's handler (which calls the one it replaced) is installed, the first SIGTERM or
    SIGINT is left to it (stop after the batch); a second one stops at once."""
    restore = signals.install()
    ours = signal.getsignal(signal.SIGTERM)
    seen = []

    def wrapper(signum, frame):  # what Lightning's _HandlersCompose does
        seen.append(signum)
        ours(signum, frame)

    try:
        signal.signal(signal.SIGTERM, wrapper)
        os.kill(os.getpid(), signal.SIGINT)  # routed to the wrapper as SIGTERM
        time.sleep(0.1)
        assert seen == [signal.SIGTERM]
        with pytest.raises(signals.Terminated):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)
    finally:
        signals.reset_deferral()
        restore()


# ------------------------------------------------------------------------------------------- real processes
SYNTH = ["resolution=160,128", "num_models=3", "progress=false", "preview=false", "workers=2", "num_test_images=0"]


@pytest.mark.slow
def test_sigterm_to_synth_stops_workers_marks_partial_and_rerun_names_it(tmp_path):
    from datamodules.synthetic.world import PARTIAL_MARKER

    tag, out = uuid.uuid4().hex, tmp_path / "world"
    proc = _start("vusnet.cli.synth", [f"out={out}", "num_images=400", *SYNTH], tmp_path, tag)
    images = out / "images"
    assert _wait_for(lambda: images.is_dir() and len(list(images.glob("*.jpg"))) >= 4, proc, 120)
    assert len(_tagged_processes(tag)) >= 3  # the parent and its 2 workers
    proc.send_signal(signal.SIGTERM)
    text = proc.communicate(timeout=30)[0].decode()
    assert proc.returncode == 143, text[-2000:]
    assert _no_orphans(tag) == []
    assert (out / PARTIAL_MARKER).is_file() and not (out / "world.json").exists()
    assert f"incomplete world left in {out}" in text and "overwrite=true" in text
    assert not [p for p in out.rglob("*") if ".tmp-" in p.name]

    rerun = _start("vusnet.cli.synth", [f"out={out}", "num_images=2", *SYNTH], tmp_path, tag)
    text = rerun.communicate(timeout=120)[0].decode()
    assert rerun.returncode == 1
    assert f"out={out}: a partial world from an interrupted build is there" in text and "overwrite=true" in text
    again = _start("vusnet.cli.synth", [f"out={out}", "num_images=2", "overwrite=true", *SYNTH], tmp_path, tag)
    text = again.communicate(timeout=120)[0].decode()
    assert again.returncode == 0, text[-2000:]
    assert (out / "world.json").is_file() and not (out / PARTIAL_MARKER).exists()
    assert len(list((out / "images").glob("*.jpg"))) == 2


_HALF_SENT = """
import gc, os, struct, sys, time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing.queues import SimpleQueue

from datamodules.synthetic.world import _stop_pool


def half_send(flag):
    # What a worker ended in the middle of sending its result leaves: a header and part of the message.
    (results,) = [q for q in gc.get_objects() if type(q) is SimpleQueue]
    os.write(results._writer.fileno(), struct.pack("!i", 1 << 20) + bytes(100))
    open(flag, "w").close()
    time.sleep(600)


if __name__ == "__main__":
    flag = sys.argv[1]
    ex = ProcessPoolExecutor(max_workers=2)
    futures = [ex.submit(half_send, flag) for _ in range(4)]
    while not os.path.exists(flag):
        time.sleep(0.01)
    time.sleep(0.2)  # the pool's thread is now waiting for the rest of the message
    manager = ex._executor_manager_thread
    _stop_pool(ex)
    print("manager thread ended:", not manager.is_alive(), flush=True)
"""


def test_stopping_the_pool_after_a_worker_died_mid_send_lets_the_process_exit(tmp_path):
    """The pool's thread, left reading half a result, would keep the interpreter from exiting after a
    signal (a build then hangs instead of exiting 143)."""
    script = tmp_path / "half_sent.py"
    script.write_text(_HALF_SENT)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    try:
        done = subprocess.run(
            [sys.executable, str(script), str(tmp_path / "flag")], env=env, capture_output=True, text=True, timeout=60
        )
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"the process did not exit after _stop_pool: {exc.stdout!r}")
    assert done.returncode == 0, done.stderr[-2000:]
    assert "manager thread ended: True" in done.stdout


def test_synth_refuses_out_of_range_values_naming_the_key(tmp_path, capfd):
    from vusnet.cli.synth import main

    for arg, message in (
        ("num_images=-1", "config key 'num_images': expected an integer >= 0, got -1"),
        ("resolution=0,0", "config key 'resolution': expected [width, height], two integers >= 1 (pixels)"),
        ("uncommon_fraction=2.0", "config key 'uncommon_fraction': expected a probability in [0, 1], got 2.0"),
    ):
        with pytest.raises(SystemExit):
            main([f"out={tmp_path / 'w'}", arg, "progress=false"])
        assert message in capfd.readouterr().err
    assert not (tmp_path / "w").exists()
    (tmp_path / "keep").mkdir()
    (tmp_path / "keep" / "mine.txt").write_text("not a world")
    with pytest.raises(SystemExit, match="is not a world: it is never deleted"):
        main([f"out={tmp_path / 'keep'}", "overwrite=true", "num_images=1", "num_test_images=0", "progress=false"])
    assert (tmp_path / "keep" / "mine.txt").read_text() == "not a world"


SMOKE = ["experiment=smoke", "logger=none", "data.num_workers=0"]


@pytest.mark.slow
def test_sigterm_to_train_while_it_builds_its_world(tmp_path):
    tag = uuid.uuid4().hex
    run_dir = tmp_path / "run"
    args = [*SMOKE, "++data.world.num_images=400", "++data.world.workers=2", f"hydra.run.dir={run_dir}"]
    proc = _start("vusnet.cli.train", args, tmp_path, tag)
    cache = tmp_path / "cache" / "synth"

    def building() -> bool:
        tmps = list(cache.glob(".tmp-*")) if cache.is_dir() else []
        return bool(tmps) and len(list((tmps[0] / "images").glob("*.jpg"))) >= 4

    assert _wait_for(building, proc, 180)
    proc.send_signal(signal.SIGTERM)
    text = proc.communicate(timeout=60)[0].decode()
    assert proc.returncode == 143, text[-3000:]
    assert _no_orphans(tag) == []
    assert list(cache.glob(".tmp-*")) == [] and list(cache.iterdir()) == []
    assert json.loads((run_dir / "status.json").read_text())["status"] == "interrupted"


@pytest.mark.slow
def test_sigterm_during_fit_writes_last_ckpt_and_status_interrupted(tmp_path):
    tag = uuid.uuid4().hex
    run_dir = tmp_path / "run"
    args = [
        "experiment=tiny",
        "logger=none",
        "trainer.max_steps=500",
        "trainer.max_epochs=100",
        f"hydra.run.dir={run_dir}",
    ]
    proc = _start("vusnet.cli.train", args, tmp_path, tag)
    last = run_dir / "checkpoints" / "last.ckpt"
    assert _wait_for(last.is_file, proc, 300), proc.communicate(timeout=30)[0].decode()[-3000:]
    proc.send_signal(signal.SIGTERM)
    text = proc.communicate(timeout=120)[0].decode()
    assert proc.returncode == 143, text[-3000:]
    status = json.loads((run_dir / "status.json").read_text())
    assert status["status"] == "interrupted" and status["checkpoint"] == str(last)
    ckpt = read_checkpoint(last, require=RESUME_KEYS)
    assert 1 <= ckpt["global_step"] < 500
    assert not [p for p in last.parent.iterdir() if ".tmp-" in p.name]
    assert _no_orphans(tag) == []
