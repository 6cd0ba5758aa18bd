"""Hostile prediction files: refused from their declared sizes, before any array data is read."""

from __future__ import annotations

import io
import pickle
import zipfile

import h5py
import numpy as np
import pytest
from numpy.lib import format as npy_format

from physgaia_env.cli import main
from physgaia_env.tasks import prediction_files
from physgaia_env.tasks.prediction_files import (
    MAX_POINTS_PER_PARTICLE,
    MIN_POINT_LIMIT,
    PredictionFileError,
    forecast_info,
    max_forecast_points,
    read_forecast,
    read_parameters,
    write_forecast,
)


def npy_member(header_shape, data: bytes, descr="<f4") -> bytes:
    """An .npy file whose header declares ``header_shape`` and whose payload is ``data``."""
    buffer = io.BytesIO()
    npy_format.write_array_header_1_0(buffer, {"descr": descr, "fortran_order": False, "shape": tuple(header_shape)})
    return buffer.getvalue() + data


def zip_of(path, members: dict[str, bytes], method=zipfile.ZIP_STORED):
    with zipfile.ZipFile(path, "w", compression=method) as archive:
        for name, payload in members.items():
            archive.writestr(name, payload)
    return path


def deflated_zeros_npz(path, shape):
    """A zip bomb: an .npy member of zeros declaring ``shape`` float32, streamed through deflate."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        with archive.open("positions.npy", "w", force_zip64=True) as member:
            member.write(npy_member(shape, b""))
            left = int(np.prod(shape)) * 4
            chunk = bytes(1 << 22)
            while left:
                member.write(chunk[: min(left, len(chunk))])
                left -= min(left, len(chunk))
    return path


@pytest.fixture
def no_data_reads(monkeypatch):
    """Fail the test if any member's array data is read."""

    def forbidden(*args, **kwargs):
        raise AssertionError("array data was read before the declared size was refused")

    monkeypatch.setattr(npy_format, "read_array", forbidden)


def test_zip_bomb_is_refused_from_its_declared_shape_before_inflating(tmp_path, monkeypatch, no_data_reads):
    monkeypatch.setattr(prediction_files, "MIN_POINT_LIMIT", 1000)  # a small bomb stands for a 3 GB one
    bomb = deflated_zeros_npz(tmp_path / "bomb.npz", (48, 200_000, 3))  # 115 MB of zeros
    assert bomb.stat().st_size < 200_000
    with pytest.raises(PredictionFileError, match=r"bomb\.npz: member 'positions' declares 200000 points, more than "
                                                  r"the 1000 allowed against a ground truth of 10 particles"):
        read_forecast(bomb, frames=48, n_particles=10)
    with pytest.raises(PredictionFileError, match=r"member 'positions' declares shape \(48, 200000, 3\).*"
                                                  r"protocol scores 12 frames: expected \(12, M, 3\)"):
        read_forecast(bomb, frames=12, n_particles=10**6)


def test_point_limit_follows_the_ground_truth():
    assert max_forecast_points(10) == MIN_POINT_LIMIT
    assert max_forecast_points(10 * MIN_POINT_LIMIT) == MAX_POINTS_PER_PARTICLE * 10 * MIN_POINT_LIMIT


def test_header_claiming_536_gib_is_refused_without_allocating(tmp_path, no_data_reads):
    path = zip_of(tmp_path / "liar.npz", {"positions.npy": npy_member((48, 10**9, 3), bytes(96))})
    for kwargs in ({}, {"frames": 48, "n_particles": 10**9}):
        with pytest.raises(PredictionFileError, match=r"liar\.npz: member 'positions' declares shape \(48, 1000000000, 3\) "
                                                      r"dtype float32 \(576000000000 bytes of data\).*holds 96 bytes"):
            read_forecast(path, **kwargs)


def test_zip_directory_claiming_an_impossible_inflation_is_refused(tmp_path, no_data_reads):
    path = zip_of(tmp_path / "forged.npz", {"positions.npy": npy_member((2, 2, 3), bytes(48))}, zipfile.ZIP_DEFLATED)
    data = bytearray(path.read_bytes())
    entry = data.index(b"PK\x01\x02")  # central directory record: uncompressed size at offset 24
    data[entry + 24 : entry + 28] = (10**9).to_bytes(4, "little")
    path.write_bytes(bytes(data))
    with pytest.raises(PredictionFileError, match=r"member 'positions' claims 1000000000 bytes from \d+ deflated bytes"):
        read_forecast(path)


def test_raw_pickle_member_is_refused(tmp_path):
    payload = pickle.dumps({"positions": [[0.0, 0.0, 0.0]]})
    path = zip_of(tmp_path / "pickled.npz", {"positions.npy": payload})
    with pytest.raises(PredictionFileError, match=r"pickled\.npz: member 'positions' is not a valid \.npy array .*"
                                                  r"never pickles"):
        read_forecast(path)
    params = zip_of(tmp_path / "pickled_params.npz", {"params/jelly/poissons_ratio.npy": payload})
    with pytest.raises(PredictionFileError, match=r"member 'params/jelly/poissons_ratio' is not a valid \.npy array"):
        read_parameters(params)


def test_object_array_member_is_refused(tmp_path):
    np.savez(tmp_path / "objects.npz", positions=np.array([None, 1.0], dtype=object))
    with pytest.raises(PredictionFileError, match=r"objects\.npz: member 'positions' holds Python objects"):
        forecast_info(tmp_path / "objects.npz")


def test_unknown_and_non_npy_members_are_refused(tmp_path):
    np.savez(tmp_path / "extra.npz", positions=np.zeros((2, 2, 3), np.float32), notes=np.zeros(3))
    with pytest.raises(PredictionFileError, match=r"member 'notes' is not part of a forecast"):
        read_forecast(tmp_path / "extra.npz")
    path = zip_of(tmp_path / "text.npz", {"positions.npy": npy_member((1, 1, 3), bytes(12)), "readme.txt": b"hi"})
    with pytest.raises(PredictionFileError, match=r"member 'readme.txt' is not an \.npy array"):
        read_forecast(path)


def test_hdf5_dataset_is_checked_before_it_is_read(tmp_path):
    with h5py.File(tmp_path / "huge.h5", "w") as f:
        f.create_dataset("positions", shape=(48, 10**8, 3), dtype="f4", chunks=(1, 1024, 3), compression="gzip")
    with pytest.raises(PredictionFileError, match=r"huge\.h5: member 'positions' declares 100000000 points"):
        read_forecast(tmp_path / "huge.h5", frames=48, n_particles=1000)


def test_evaluate_refuses_a_bomb_naming_file_and_member(tmp_path, monkeypatch, capsys):
    from physgaia_env.tasks import ForecastTask
    from physgaia_env.tasks.rollout import Trajectory

    def tiny_truth(scene, *, seed, quality, protocol):
        n = 4
        positions = np.broadcast_to(np.eye(4, 3, dtype=np.float32), (60, n, 3)).copy()
        truth = Trajectory("BouncingBalls", seed, quality, 30.0, {}, positions, None,
                           np.zeros(n, np.int32), np.zeros(n, np.int32), ("ball",), ("ball",), np.arange(60))
        return ForecastTask(truth, protocol)

    monkeypatch.setattr(ForecastTask, "simulate", tiny_truth)
    monkeypatch.setattr(prediction_files, "MIN_POINT_LIMIT", 100)
    deflated_zeros_npz(tmp_path / "bomb.npz", (48, 50_000, 3))
    assert main(["evaluate", "forecast", str(tmp_path / "bomb.npz"), "--scene", "BouncingBalls", "--seed", "0"]) == 2
    err = capsys.readouterr().err
    assert "bomb.npz: member 'positions' declares 50000 points, more than the 100 allowed" in err
    assert not (tmp_path / "bomb.json").exists()
    write_forecast(tmp_path / "fine.npz", np.zeros((48, 4, 3)), model="zeros")
    assert main(["evaluate", "forecast", str(tmp_path / "fine.npz"), "--scene", "BouncingBalls", "--seed", "0",
                 "--name", "run.v2"]) == 0
    assert "TD" in capsys.readouterr().out and (tmp_path / "run.v2.json").is_file()
