"""The Ray executor of `generate` on a real local Ray cluster: same files as the process executor, and an
interrupted Ray run resumes like a process run does."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time

import h5py
import numpy as np
import pytest
from conftest import start_in_own_session

from physgaia_env.data import generate, validate

ray = pytest.importorskip("ray", reason='the Ray executor is tested when Ray is installed (it is in the "test" extra)')

SETTINGS = dict(quality="draft", width=16, height=18, cameras=["train_0"], observations=("rgb", "mask"), policy="random",
                progress=False)
#: attributes that differ between two recordings of the same episode: when it was completed, and the checksum covering that
TIME_ATTRIBUTES = {"created_utc", "metadata_sha256"}


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()


def _contents(path) -> dict:
    """Every attribute and dataset of an episode file, by path (time attributes left out)."""
    contents = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            for key, value in obj.attrs.items():
                if not (name == "" and key in TIME_ATTRIBUTES):
                    contents[f"/{name}@{key}"] = np.asarray(value).tolist()
            if isinstance(obj, h5py.Dataset):
                contents[f"/{name}"] = obj[()]
        visit("", f)
        f.visititems(visit)
    return contents


def test_ray_files_are_identical_to_the_process_executors(local_ray, tmp_path):
    by_ray = generate("JellyParty", episodes=2, seed=3, frames=4, out=tmp_path / "ray", executor="ray", **SETTINGS)
    by_process = generate("JellyParty", episodes=2, seed=3, frames=4, out=tmp_path / "process", workers=0, **SETTINGS)
    assert [p.name for p in by_ray] == [p.name for p in by_process]
    for ours, theirs in zip(by_ray, by_process):
        assert validate(ours).ok, validate(ours).summary()
        a, b = _contents(ours), _contents(theirs)
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"{ours.name}: {key}")


DRIVER = textwrap.dedent('''
    import sys
    import ray
    from physgaia_env.data import generate

    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False, configure_logging=False)
    generate("JellyParty", episodes=4, seed=0, frames=12, quality="draft", width=16, height=18, cameras=["train_0"],
             out=sys.argv[1], executor="ray", progress=False)
''')


def test_an_interrupted_ray_run_resumes(local_ray, tmp_path):
    out = tmp_path / "interrupted"
    process = start_in_own_session([sys.executable, "-c", DRIVER, str(out)])
    deadline = time.monotonic() + 120
    while not list(out.glob("*.h5")) and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert process.poll() is None and list(out.glob("*.h5")), process.stdout.read().decode()[-3000:]
    process.send_signal(signal.SIGINT)  # Ctrl-C to the driver
    output = process.communicate(timeout=60)[0].decode()
    assert process.returncode != 0, output[-3000:]
    finished = {p.name: p.stat().st_mtime_ns for p in out.glob("*.h5")}
    assert 1 <= len(finished) < 4 and all(validate(out / name).ok for name in finished)

    paths = generate("JellyParty", episodes=4, seed=0, frames=12, quality="draft", width=16, height=18, cameras=["train_0"],
                     out=out, executor="ray", progress=False)
    assert len(paths) == 4 and all(validate(path).ok for path in paths)
    assert {name: (out / name).stat().st_mtime_ns for name in finished} == finished  # finished episodes were skipped
    assert sorted(p.name for p in out.iterdir() if p.suffix != ".h5") == []  # no partial or lock file left
