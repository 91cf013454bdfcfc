"""RADIal CalibrationTable.npy loader: a synthetic table in that format, and corrupt ones."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from deeperradar.hwconfig import ConfigError, load_profile
from deeperradar.hwconfig.calibration import (
    calibration_steering_matrix,
    load_calibration_table,
)
from deeperradar.hwconfig.errors import DataError
from deeperradar.hwconfig.geometry import steering_matrix, virtual_positions_m
from deeperradar.hwconfig.profile import Profile


@pytest.fixture(scope="module")
def p() -> Profile:
    return load_profile("mini")


def synthetic_table(p: Profile) -> dict[str, Any]:
    """A small table in RADIal's layout, built from the geometry (0.5 deg azimuth steps)."""
    az = np.linspace(-40.0, 40.0, 161)
    el = np.array([-2.0, 0.0, 2.0])
    pos = virtual_positions_m(p)  # (192, 2) y, z; index t*16 + r
    th, ph = np.deg2rad(az)[:, None, None], np.deg2rad(el)[None, None, :]
    path = pos[None, :, 0, None] * np.sin(th) * np.cos(ph) + pos[None, :, 1, None] * np.sin(ph)
    signal = np.exp(2j * np.pi * path / p.wavelength_m)  # (161, 192, 3) complex128
    return {
        "Signal": signal,
        "H": np.hanning(p.n_virtual),
        "Azimuth_table": az,
        "Elevation_table": el,
    }


def save(path: Path, obj: object) -> Path:
    np.save(path, np.array(obj, dtype=object), allow_pickle=True)
    return path


def test_synthetic_table_reproduces_the_geometry_steering(tmp_path: Path, p: Profile) -> None:
    table = load_calibration_table(save(tmp_path / "CalibrationTable.npy", synthetic_table(p)), p)
    assert table.signal.shape == (161, 192, 3) and table.signal.dtype == np.complex64
    s = calibration_steering_matrix(table, p)
    assert s.shape == (p.n_angle, 192) and s.dtype == np.complex64
    np.testing.assert_allclose(s, steering_matrix(p), atol=5e-3)
    rx = [0, 7, 13]
    sub = calibration_steering_matrix(table, p, rx=rx)
    np.testing.assert_allclose(sub, steering_matrix(p, rx=rx), atol=5e-3)
    on_grid = calibration_steering_matrix(table, p, angles=np.deg2rad([-10.0, 0.0, 25.5]))
    np.testing.assert_allclose(
        on_grid, steering_matrix(p, angles=np.deg2rad([-10.0, 0.0, 25.5])), atol=1e-5
    )
    windowed = calibration_steering_matrix(table, p, rx=rx, apply_window=True)
    cols = [t * 16 + r for t in range(12) for r in rx]
    np.testing.assert_allclose(windowed, sub * np.hanning(192)[cols], atol=1e-6)


def test_angles_outside_the_table_are_rejected(tmp_path: Path, p: Profile) -> None:
    table = load_calibration_table(save(tmp_path / "t.npy", synthetic_table(p)))
    with pytest.raises(ConfigError, match="outside"):
        calibration_steering_matrix(table, p, angles=np.deg2rad([45.0]))


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.pop("Signal"), "missing keys"),
        (lambda d: d.update(signal=d.pop("Signal")), "Signal"),
        (lambda d: d.update(Signal=d["Signal"][:, :, 0]), "Signal must be complex"),
        (lambda d: d.update(Signal=d["Signal"].real), "Signal must be complex"),
        (lambda d: d.update(Signal=d["Signal"][:, :100]), "virtual channels"),
        (lambda d: d.update(Azimuth_table=d["Azimuth_table"][:-1]), "Azimuth_table"),
        (lambda d: d.update(Azimuth_table=d["Azimuth_table"][::-1]), "ascending"),
        (lambda d: d.update(Elevation_table=np.array(["a", "b", "c"])), "Elevation_table"),
        (lambda d: d.update(H="hann"), "H must be"),
    ],
)
def test_corrupt_tables_are_rejected(tmp_path: Path, p: Profile, edit: Any, message: str) -> None:
    d = synthetic_table(p)
    edit(d)
    with pytest.raises(DataError, match=message):
        load_calibration_table(save(tmp_path / "bad.npy", d), p)


def test_non_dict_and_non_pickle_files_are_rejected(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="dict"):
        load_calibration_table(save(tmp_path / "list.npy", ["Signal", 1]))
    np.save(tmp_path / "plain.npy", np.zeros((3, 4)))
    with pytest.raises(DataError, match="pickled dict"):
        load_calibration_table(tmp_path / "plain.npy")
    (tmp_path / "junk.npy").write_bytes(b"not numpy at all")
    with pytest.raises(DataError, match="readable"):
        load_calibration_table(tmp_path / "junk.npy")
    with pytest.raises(DataError):
        load_calibration_table(tmp_path / "absent.npy")


class _Sneaky:
    """Unpickling this would call a function: the loader must refuse before it runs."""

    def __reduce__(self) -> tuple[Any, tuple[()]]:
        return (os.getcwd, ())


def test_pickles_with_foreign_globals_are_refused(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="getcwd"):
        load_calibration_table(save(tmp_path / "evil.npy", {"Signal": _Sneaky()}))
