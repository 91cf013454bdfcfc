"""RadialDataset and RADIal's synchronisation on a recording written in the real formats.

The recording (``radial_fixtures``): radar frames at 0, 200, 400, 600 and 800 ms on the common
clock, frame 2 missing chip radar_ch2; camera events at -20, 15, 190, 230, 390 and 805 ms
(none within 200 ms of frame 3); laser events at 5, 198, 610 and 790 ms; CAN every 10 ms.
RADIal's rule keeps frames 0, 1 and 4 as synchronised samples 0, 1, 2.
"""

from __future__ import annotations

import io
import json
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from radial_fixtures import RECORD, Recording, write_boxes, write_index

from deeperradar.hwconfig import ConfigError, load_profile
from deeperradar.hwconfig.adc import quantize, to_complex
from deeperradar.hwconfig.errors import DataError
from deeperradar.hwconfig.physics import Scatterers, simulate_adc
from deeperradar.training import cli_radial
from deeperradar.training.data import CameraConfig, project_points
from deeperradar.training.data.radial import RadialDataset
from deeperradar.training.data.radial_camera import (
    CALIB_K,
    RADIAL_CAMERA_POSITION_M,
    level_to_camera,
    resize_to_camera,
    rotation_matrix,
)
from deeperradar.training.data.radial_sensors import LaserMount, decode_jpeg, laser_records
from deeperradar.training.data.radial_sync import (
    RadialRecording,
    index_recording,
    nearest_index,
    synchronise,
)

MINI = load_profile("mini")
RADAR_US = [0, 200_000, 400_000, 600_000, 800_000]
CAMERA_US = [-20_000, 15_000, 190_000, 230_000, 390_000, 805_000]
LASER = [(5_000, 7), (198_000, 8), (610_000, 9), (790_000, 10)]  # (us, sample number)
POINT = np.array([20.0, 2.0, 0.5])  # radar frame, drawn into camera event 1
LASER_PT = (10.0, 0.0, 0.1)  # distance, elevation, azimuth of each event's first point


def calibrated_pixel(p_radar: np.ndarray) -> np.ndarray:
    """Full-resolution pixel (u, v) of a radar-frame point through RADIal's camera calibration
    (camera_calib.npy: X_cam = R(rvec) X + t on laser points in axes right, forward, up with z
    from the ground; radar 0.80 m above the ground), written out with scipy's rotations."""
    from scipy.spatial.transform import Rotation

    fwd, left, up = p_radar
    x = np.array([-left, fwd, up + 0.80])
    rot = Rotation.from_rotvec([1.61803058, 0.03365624, -0.04003127]).as_matrix()
    xc = rot @ x + np.array([0.09138029, 1.38369885, 1.43674736])
    return np.array(
        [1845.41929 * xc[0] / xc[2] + 855.802458, 1788.69210 * xc[1] / xc[2] + 607.342667]
    )


def camera_image(n: int) -> np.ndarray:
    img = np.empty((1080, 1920, 3), np.uint8)
    img[:] = (20 + 30 * n, 100, 200 - 20 * n)
    if n == 1:
        u0, v0 = np.rint(calibrated_pixel(POINT)).astype(int)
        img[v0 - 30 : v0 + 30, u0 - 30 : u0 + 30] = 255
    return img


def bright_centre(image: np.ndarray) -> np.ndarray:
    """(u, v) centre of the white square, in continuous pixel coordinates."""
    vu = np.argwhere(image.min(axis=2) > 200).mean(axis=0) + 0.5
    return vu[::-1]


def radar_frames() -> list[np.ndarray]:
    rng = np.random.default_rng(3)
    targets = Scatterers(np.array([15.0]), np.array([0.2]), np.array([2.0]), np.array([800.0]))
    return [simulate_adc(MINI, targets, noise_std=30.0, rng=rng) for _ in RADAR_US]


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("radial")
    rec = Recording(MINI, drop_chip={2: "radar_ch2"})
    rec.radar = list(zip(RADAR_US, radar_frames(), strict=True))
    rec.camera = [(t, camera_image(n)) for n, t in enumerate(CAMERA_US)]
    rec.laser = [(t, s, np.array([LASER_PT, (30.0, -0.05, -0.2)])) for t, s in LASER]
    rec.can = list(range(-50_000, 850_000, 10_000))
    rec.write(root)
    write_index(
        root / "labels.csv",
        [(500, RECORD, 0), (500, RECORD, 0), (501, RECORD, 1), (502, RECORD, 2), (509, "-1", -1)],
    )
    write_boxes(
        root / "boxes.csv",
        [
            (500, [10.0, 1.0, 0.2, 4.6, 1.9, 1.5, 0.1, 1]),
            (500, [120.0, 0.0, 0.2, 4.6, 1.9, 1.5, 0.0, 1]),  # beyond the radar's range
            (501, [-1, -1, -1, -1, -1, -1, -1, -1]),
            (502, [30.0, -3.0, 0.1, 4.2, 1.8, 1.6, -0.2, 1]),
        ],
    )
    return root


def test_sync_follows_radials_rule(dataset_root: Path) -> None:
    streams = index_recording(dataset_root / RECORD)
    chips = ["radar_ch0", "radar_ch1", "radar_ch2", "radar_ch3"]
    assert sorted(streams) == ["camera", "can", *chips, "scala"]
    # Shifted timestamps land on the common clock (chips fire 50 us apart).
    assert streams["radar_ch3"].timestamp.tolist() == RADAR_US
    assert streams["radar_ch0"].timestamp[0] == 50
    table = synchronise(streams)
    assert len(table) == 3 and table.n_candidates == 5 and table.n_corrupted == 1
    # Counted per sensor as RADIal does, dropped frame or not: camera misses frame 3,
    # the laser frame 2 (198 and 610 ms are both over 200 ms from 400 ms).
    assert table.n_tolerance == {"camera": 1, "can": 0, "scala": 1}
    assert table.events["radar_ch3"].tolist() == [0, 1, 4]
    assert table.events["camera"].tolist() == [1, 2, 5]  # nearest in time, not in index
    # The 3D labels' conversion used 20 ms: the same frames survive here.
    assert synchronise(streams, tolerance_us=20_000).events["radar_ch3"].tolist() == [0, 1, 4]
    # Time of issue carries no shift: the radar's 180 ms delay then picks other frames.
    toi = synchronise(streams, mode="timeofissue")
    assert toi.events["camera"][0] == 2
    with pytest.raises(ConfigError, match="sync mode"):
        synchronise(streams, mode="nearest")


def test_nearest_index_is_argmin_with_first_on_ties() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        times = rng.integers(0, 40, rng.integers(1, 25))
        queries = rng.integers(-10, 50, 30)
        idx, dist = nearest_index(times, queries)
        ref = np.array([np.argmin(np.abs(times - q)) for q in queries])
        assert np.array_equal(idx, ref)
        assert np.array_equal(dist, np.abs(times[ref] - queries))


def test_radar_is_read_as_radial_reads_it(dataset_root: Path) -> None:
    folder = dataset_root / RECORD
    with RadialRecording(folder, MINI) as rec:
        ours = rec.adc(2)  # synchronised sample 2 = radar frame 4
        e = {s: int(rec.table.events[s][2]) for s in ("radar_ch0", "radar_ch1", "radar_ch2")}
        e["radar_ch3"] = int(rec.table.events["radar_ch3"][2])
        streams = rec.streams
    # RADIal's reader, written out: int16 from the offset, I = even, Q = odd values,
    # (sample, rx, chirp) in Fortran order, then chips ch3, ch0, ch1, ch2 along Rx.
    parts = []
    for chip in ("radar_ch3", "radar_ch0", "radar_ch1", "radar_ch2"):
        s = streams[chip]
        with s.path.open("rb") as fh:
            fh.seek(int(s.offset[e[chip]]))
            raw = np.fromfile(fh, dtype=np.int16, count=int(s.datasize[e[chip]]) // 2)
        c = raw[0::2] + 1j * raw[1::2]
        parts.append(c.reshape((MINI.n_sample, 4, MINI.n_chirp), order="F").transpose(0, 2, 1))
    radial = np.concatenate(parts, axis=2)  # (N, C, 16)
    assert np.array_equal(ours.transpose(1, 0, 2), radial)


def test_dataset_items_follow_the_sample_contract(dataset_root: Path) -> None:
    ds = RadialDataset(dataset_root, dataset_root / "boxes.csv", profile=MINI)
    assert len(ds) == 3 and [r.num_sample for r in ds.refs] == [500, 501, 502]
    s0, s1, s2 = ds[0], ds[1], ds[2]
    # Radar: synchronised samples 0 and 2 are radar frames 0 and 4, exactly as written.
    frames = radar_frames()
    assert np.array_equal(s0.adc, to_complex(quantize(frames[0], MINI)))
    assert np.array_equal(s2.adc, to_complex(quantize(frames[4], MINI)))
    with RadialRecording(dataset_root / RECORD, MINI, sync=False) as rec:
        assert len(rec) == 4 and rec.n_incomplete == 1  # radar only: frame 3 stays
        with pytest.raises(DataError, match="no synchronised camera events"):
            rec.image(0)
    assert s0.adc.dtype == np.complex64 and s0.adc.shape == (MINI.n_chirp, MINI.n_sample, 16)
    assert not np.array_equal(s0.adc, s2.adc)
    # Camera: resized to 256 x 128; frame 0 got camera event 1, frame 4 event 5.
    assert s0.image.shape == (128, 256, 3) and s0.image.dtype == np.uint8
    seen = s2.image.reshape(-1, 3)[s2.image.reshape(-1, 3).max(axis=1) > 0]  # (K, 3)
    assert np.allclose(seen.mean(axis=0), (170, 100, 100), atol=3)
    # The level view leaves what the tilted camera did not see black: right columns, top rows.
    black = s2.image.max(axis=2) == 0  # (H, W)
    assert black[:, -10:].all() and black[:2].all() and not black[10:-10, 10:-20].any()
    # The white square, drawn through RADIal's calibration, sits where the dataset's level
    # camera (CameraConfig at RADIal's camera position) projects the point.
    assert ds.camera.position_m == pytest.approx(RADIAL_CAMERA_POSITION_M)
    uv, _ = project_points(POINT[None], ds.camera)
    assert np.allclose(bright_centre(s0.image), uv[0], atol=0.5)
    radar_origin, _ = project_points(POINT[None], CameraConfig())  # the simulator's mounting
    assert np.abs(bright_centre(s0.image) - radar_origin[0]).max() > 1.5  # the test can tell
    # Scaled and cropped only: the calibrated pixel scaled by 256 / 1920, 8 rows cropped.
    plain = RadialDataset(dataset_root, dataset_root / "boxes.csv", MINI, level_camera=False)
    scaled = calibrated_pixel(POINT) * (256 / 1920) - [0.0, 8.0]
    assert np.allclose(bright_centre(plain[0].image), scaled, atol=0.35)
    # Laser: recomputed from distance and angles, +0.6 deg on even sample numbers, and
    # moved 0.38 m down into the radar frame.
    r, el, az = LASER_PT
    for sample, extra in ((s0, 0.0), (s1, np.deg2rad(0.6))):
        x, y, z, inten = sample.lidar_points[0]
        e = el + extra
        want = [r * np.cos(e) * np.cos(az), r * np.cos(e) * np.sin(az), r * np.sin(e) - 0.38]
        assert np.allclose([x, y, z], want, atol=1e-5) and inten == 0.0
    assert s0.lidar_points.shape == (2, 4) and s0.lidar_grid.shape == (4, 64, 128)
    assert s0.lidar_grid[0].sum() > 0
    # Boxes: in the radar frame, w = dim_Y, l = dim_X; the 120 m box is out of view.
    assert s0.boxes.dtype == np.float32 and s0.boxes.shape == (1, 7)
    assert np.allclose(s0.boxes[0], [10.0, 1.0, 0.2, 1.9, 4.6, 1.5, 0.1])
    assert s1.boxes.shape == (0, 7) and s2.boxes.shape == (1, 7)
    assert (s0.source_frame, s2.split, s0.velocity.shape) == (500, "test", (1,))
    assert len(RadialDataset(dataset_root, dataset_root / "boxes.csv", MINI, split="test")) == 3
    # Pickles without open files (DataLoader workers), and reads the same again.
    clone = pickle.loads(pickle.dumps(ds))
    assert np.array_equal(clone[2].adc, s2.adc)
    ds.close()


def test_modalities_left_out_are_zeros(dataset_root: Path) -> None:
    ds = RadialDataset(dataset_root, dataset_root / "boxes.csv", MINI, modalities=("radar",))
    s = ds[0]
    assert not s.image.any() and s.image.shape == (128, 256, 3)
    assert s.lidar_points.shape == (0, 4) and not s.lidar_grid.any()
    cam = RadialDataset(dataset_root, dataset_root / "boxes.csv", MINI, modalities=("camera",))
    assert not cam[0].adc.any() and cam[0].image.any()


def test_bad_input_gets_a_clear_error(dataset_root: Path, tmp_path: Path) -> None:
    boxes = dataset_root / "boxes.csv"
    with pytest.raises(ConfigError, match="modalities"):
        RadialDataset(dataset_root, boxes, MINI, modalities=("sonar",))
    with pytest.raises(ConfigError, match="split"):
        RadialDataset(dataset_root, boxes, MINI, split="training")
    with pytest.raises(ConfigError, match="sync_mode"):
        RadialDataset(dataset_root, boxes, MINI, sync_mode="nearest")
    with pytest.raises(ConfigError, match="tolerance_us >= 0"):
        RadialDataset(dataset_root, boxes, MINI, tolerance_us=-1)
    with pytest.raises(DataError, match="no labelled frame"):
        RadialDataset(dataset_root, boxes, MINI, split="val")
    index = write_index(tmp_path / "index.csv", [(500, RECORD, 7)])
    ds = RadialDataset(dataset_root, boxes, MINI, index_csv=index)
    with pytest.raises(DataError, match="synchronised sample 7 of .* which has 3"):
        ds[0]
    index = write_index(tmp_path / "index2.csv", [(500, "RECORD@2020-11-22_12.49.56", 0)])
    with pytest.raises(DataError, match="are missing"):
        RadialDataset(dataset_root, boxes, MINI, index_csv=index)
    index.write_text("numSample,dataset\n500,x\n")
    with pytest.raises(DataError, match="dataset_index"):
        RadialDataset(dataset_root, boxes, MINI, index_csv=index)
    with pytest.raises(DataError, match="not a directory"):
        RadialDataset(tmp_path / "none", boxes, MINI)
    radial = RadialDataset(dataset_root, boxes, "radial", modalities=("radar",))
    with pytest.raises(DataError, match="expected .* bytes"):
        radial[0]  # the fixture's chips hold mini-sized frames


def test_corrupt_sensor_events_are_refused(dataset_root: Path, tmp_path: Path) -> None:
    import shutil

    folder = tmp_path / RECORD
    shutil.copytree(dataset_root / RECORD, folder)
    with RadialRecording(folder, MINI) as rec:
        cam, laser = rec.streams["camera"], rec.streams["scala"]
    mjpg = bytearray(cam.path.read_bytes())
    o = int(cam.offset[1])
    mjpg[o : o + 64] = b"\x00" * 64  # camera event 1 no longer starts as a JPEG
    cam.path.write_bytes(bytes(mjpg))
    laser.path.write_bytes(laser.path.read_bytes()[: int(laser.offset[1]) + 40])  # truncated
    with RadialRecording(folder, MINI) as rec:
        with pytest.raises(DataError, match="not a decodable JPEG"):
            rec.image(0)
        assert rec.image(1).shape == (1080, 1920, 3)
        with pytest.raises(DataError, match="runs past the end"):
            rec.laser(1)


def test_sensor_decoders_refuse_what_is_not_their_format() -> None:
    with pytest.raises(DataError, match="whole number of 32-byte points"):
        laser_records(b"\0" * 40, "x_scala.bin sample 3")
    assert laser_records(b"\0" * 64, "x").shape == (2,)
    with pytest.raises(DataError, match="^x_camera.mjpg sample 0: expected a JPEG frame, got PNG$"):
        buf = io.BytesIO()
        Image.new("RGB", (32, 32)).save(buf, format="PNG")
        decode_jpeg(buf.getvalue(), "x_camera.mjpg sample 0")
    with pytest.raises(DataError, match=r"must be 1920 x 1080 RGB .* got shape \(540, 960, 3\)"):
        resize_to_camera(np.zeros((540, 960, 3), np.uint8), CameraConfig())
    with pytest.raises(ConfigError, match="taller"):
        resize_to_camera(np.zeros((1080, 1920, 3), np.uint8), CameraConfig(width=64, height=64))
    full = resize_to_camera(np.full((1080, 1920, 3), 77, np.uint8), CameraConfig(480, 270))
    assert full.shape == (270, 480, 3) and np.all(full == 77)
    with pytest.raises(ConfigError, match="position_m"):
        LaserMount(position_m=(0.0, float("nan"), 0.0))
    with pytest.raises(ConfigError, match="intensity_scale"):
        LaserMount(intensity_scale=0.0)


def test_check_cli_reports_the_sync_and_the_join(dataset_root: Path, tmp_path: Path) -> None:
    boxes = dataset_root / "boxes.csv"
    out = subprocess.run(
        [sys.executable, "-m", "deeperradar.training.cli_radial", "--radial-root",
         str(dataset_root), "--radial-labels", str(boxes), "--profile", "mini",
         "--json", str(tmp_path / "sync.json")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert f"| {RECORD} | test | 5 | 1 | camera 1, can 0, scala 1 | 3 | 3 | 0 |" in out.stdout
    report = json.loads((tmp_path / "sync.json").read_text())
    assert report[0]["synchronised"] == 3 and report[0]["past_end"] == 0
    index = write_index(tmp_path / "index.csv", [(500, RECORD, 0), (502, RECORD, 3)])
    args = ["--radial-root", str(dataset_root), "--radial-labels", str(boxes), "--profile", "mini"]
    assert cli_radial.main([*args, "--index-csv", str(index)]) == 1  # 502 past the end
    out = subprocess.run(
        [sys.executable, "-m", "deeperradar.training.cli_radial", "--radial-root",
         str(tmp_path / "absent"), "--radial-labels", str(boxes)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines() == [
        "python -m deeperradar.training.cli_radial: error: "
        f"RADIal root {tmp_path / 'absent'} is not a directory"
    ]


def test_a_full_size_radial_frame_matches_radials_hard_coded_reshape(tmp_path: Path) -> None:
    radial = load_profile("radial")
    rng = np.random.default_rng(5)
    shape = (radial.n_chirp, radial.n_sample, radial.n_rx)  # (256, 512, 16)
    adc = (rng.integers(-2000, 2000, shape) + 1j * rng.integers(-2000, 2000, shape)).astype(
        np.complex64
    )
    rec = Recording(radial)
    rec.radar = [(0, adc)]
    folder = rec.write(tmp_path)
    with RadialRecording(folder, radial) as r:
        ours = r.adc(0)
    assert np.array_equal(ours, adc)
    # rpl's numbers: 512 samples per chirp, 4 Rx per chip, 256 chirps; chips ch3, ch0, ch1, ch2.
    parts = []
    for chip in ("radar_ch3", "radar_ch0", "radar_ch1", "radar_ch2"):
        raw = np.fromfile(folder / f"{RECORD}_{chip}.bin", dtype=np.int16)
        c = raw[0::2] + 1j * raw[1::2]
        parts.append(np.reshape(c, (512, 4, 256), order="F").transpose(0, 2, 1))
    assert np.array_equal(ours.transpose(1, 0, 2), np.concatenate(parts, axis=2))


def test_radial_camera_calibration_constants() -> None:
    from scipy.spatial.transform import Rotation

    # CameraConfig scales exactly RADIal's intrinsics.
    assert CameraConfig(width=1920, height=1080).intrinsics == pytest.approx(CALIB_K)
    rvec = (0.3, -1.2, 0.5)
    assert np.allclose(rotation_matrix(rvec), Rotation.from_rotvec(rvec).as_matrix())
    assert np.allclose(rotation_matrix((0.0, 0.0, 0.0)), np.eye(3))
    # 1.37 m behind the radar, 0.65 m above it; looking 2.7 deg down and 2.7 deg left.
    assert np.allclose(RADIAL_CAMERA_POSITION_M, (-1.372, 0.020, 0.651), atol=1e-3)
    axis = level_to_camera().T @ np.array([0.0, 0.0, 1.0])  # optical axis, level axes
    assert np.degrees(np.arctan2(-axis[1], axis[2])) == pytest.approx(-2.72, abs=0.01)
    assert np.degrees(np.arctan2(-axis[0], axis[2])) == pytest.approx(2.68, abs=0.01)
