"""esrl.io.stage_lock: parallel jobs compute a shared stage once."""
import multiprocessing as mp
import time

from esrl.io.stage_lock import stage_lock


def _hold(entry, held, release_after):
    with stage_lock(entry):
        (entry.parent / "held").write_text("1")
        held.set()
        time.sleep(release_after)
        (entry.parent / "done").write_text("1")


def test_a_second_process_waits_until_the_first_releases(tmp_path):
    entry = tmp_path / "cache" / "learn-abc"
    held = mp.get_context("spawn").Event()
    child = mp.get_context("spawn").Process(target=_hold, args=(entry, held, 1.0))
    child.start()
    assert held.wait(60)
    t0 = time.perf_counter()
    with stage_lock(entry):
        waited = time.perf_counter() - t0
        # inside the lock only after the holder finished its block
        assert (tmp_path / "cache" / "done").exists()
    child.join(10)
    assert child.exitcode == 0
    assert waited > 0.3


def test_lock_is_released_when_the_holder_dies(tmp_path):
    entry = tmp_path / "learn-x"
    ctx = mp.get_context("spawn")
    held = ctx.Event()
    child = ctx.Process(target=_hold, args=(entry, held, 60.0))
    child.start()
    assert held.wait(60)
    child.kill()
    child.join(10)
    t0 = time.perf_counter()
    with stage_lock(entry):
        pass
    assert time.perf_counter() - t0 < 5.0
    assert not (tmp_path / "done").exists()


def test_no_entry_no_lock_file(tmp_path):
    with stage_lock(None):
        pass
    assert list(tmp_path.iterdir()) == []


def test_unwritable_cache_warns_and_goes_on(tmp_path, caplog):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    ran = []
    with stage_lock(blocker / "sub" / "learn-y"):
        ran.append(1)
    assert ran == [1]
    assert "could not create the lock" in caplog.text
