"""The synthetic multi-modal dataset: radar ADC, camera image, LiDAR and 3D boxes per scene.

``SyntheticDataset(profile, split, seed, size, config)[i]`` is a ``Sample``, generated on
the fly and deterministic per (seed, split, index): each sample's generator comes from
``np.random.SeedSequence([seed, split_id, index])`` and is split into independent streams per
stage (layout, radar, camera, LiDAR), so switching one modality off never changes another;
a condition's own effects (rain's radar backscatter, the camera's night noise and rain
streaks, the LiDAR's false returns) draw from three more streams of the same sequence, so a
frame under any condition shows the same scene, car colours and noise as the clear frame.
Splits use disjoint seed spaces; scenes drawn from the RADIal labels also use disjoint
frame sets (blocks of consecutive frames, see ``scenes.split_of_frame``).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.array_errors import (
    ArrayErrors,
    calibrated_steering_matrix,
    draw_array_errors,
)
from deeperradar.hwconfig.errors import ConfigError, DataError
from deeperradar.hwconfig.geometry import validate_tx
from deeperradar.hwconfig.profile import Profile, load_profile

from .camera import CameraConfig, render_image
from .condition_lidar import condition_scan
from .conditions import CLEAR, Condition
from .layouts import random_scene
from .lidar import LidarConfig, polar_pillars
from .observability import ignore_flags
from .radar_scene import PRESETS, RadarSceneConfig, simulate_radar
from .rain_radar import wet_reflection
from .scenes import (
    SPLITS,
    LayoutConfig,
    Scene,
    boxes_in_radar_view,
    find_radial_labels,
    frames_of_split,
    scene_from_boxes,
)
from .weather import Weather

log = logging.getLogger(__name__)

SPLIT_IDS = {"train": 0, "val": 1, "test": 2}
DEFAULT_SIZES = {"train": 4000, "val": 500, "test": 500}
MODALITIES = ("radar", "camera", "lidar")
# Entropy tag of the radar instance's stream: SeedSequence([seed, _ARRAY_TAG]) never equals
# a sample's SeedSequence([seed, split, index]).
_ARRAY_TAG = 0x41525259


@dataclass(frozen=True)
class SceneConfig:
    """Knobs of the simulated scenes. The flat levels override the same fields of ``radar``.

    ``modalities`` lists what to simulate; a modality left out yields zeros of the contract
    shape (empty LiDAR points), which saves time for single-modality training.
    The default is the realistic setting (varied roads, link-budget noise, dense clutter,
    roadside objects, physical ghosts, ground bounce, dominant scatterers, imperfect
    calibration); ``SceneConfig.preset("highway")`` and ``("clean")`` are the earlier
    simulators' settings, for comparison. ``condition`` (``conditions.CONDITIONS``) sets the
    weather, the road and the light; the stage configs below carry its changes.
    """

    n_cars: tuple[int, int] = (1, 6)
    min_range_m: float = 5.0
    max_range_m: float = 100.0
    clutter_level: float = 1.0
    ghost_level: float = 1.0
    noise_level: float = 1.0
    weather: Weather = field(default_factory=Weather)
    use_radial_labels: bool = False
    radial_labels_path: str | None = None
    modalities: tuple[str, ...] = MODALITIES
    layout: LayoutConfig = field(default_factory=LayoutConfig)
    radar: RadarSceneConfig = field(default_factory=RadarSceneConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    # Out of the repr: the repr names the frame caches, and the clear condition must keep
    # the name of the frames made before conditions existed; ``training.selection`` adds a
    # condition other than clear to the cache's description.
    condition: Condition = field(default=CLEAR, repr=False)

    @staticmethod
    def preset(name: str, **overrides: object) -> SceneConfig:
        """``"realistic"`` (the default: varied highway, rural and urban scenes, ground bounce,
        a few dominant scatterers per car, an element pattern), ``"highway"`` (the simulator
        before those: straight 3.5 m lanes with the radar on a lane centre, the same clutter
        and noise) or ``"clean"`` (the earlier simulator: sparse clutter, no roadside objects
        or parked cars, noise 25 dB under the link budget, fixed ghosts, a perfect array);
        ``overrides`` set other fields (e.g. ``n_cars``, ``modalities``)."""
        if name not in PRESETS:
            raise ConfigError(f"unknown scene preset {name!r}; known: {PRESETS}")
        layouts = {
            "realistic": LayoutConfig(),
            "highway": LayoutConfig(kind="highway"),
            "clean": LayoutConfig.bare(),
        }
        layout = layouts[name]
        base = SceneConfig(layout=layout, radar=RadarSceneConfig.preset(name))
        try:
            return replace(base, **overrides)  # type: ignore[arg-type]
        except TypeError as err:
            raise ConfigError(f"SceneConfig.preset({name!r}): {err}") from err

    def __post_init__(self) -> None:
        unknown = set(self.modalities) - set(MODALITIES)
        if unknown:
            raise ConfigError(
                f"SceneConfig.modalities must be among {MODALITIES}, got {sorted(unknown)}"
            )
        # Validate the flat knobs through the stage configs they feed.
        self.layout_config()
        self.radar_config()

    def layout_config(self) -> LayoutConfig:
        layout = replace(
            self.layout,
            n_cars=self.n_cars,
            min_range_m=self.min_range_m,
            max_range_m=self.max_range_m,
        )
        return self.condition.layout(layout)

    def radar_config(self) -> RadarSceneConfig:
        radar = replace(
            self.radar,
            clutter_level=self.clutter_level,
            ghost_level=self.ghost_level,
            noise_level=self.noise_level,
        )
        wet = self.condition.wet_road
        if wet is None:
            return radar
        # A wet road: a better mirror for the ground bounce, less diffuse road backscatter.
        road_db = radar.clutter.road_gamma_db + wet.road_gamma_change_db
        return replace(
            radar,
            ground_reflection=wet_reflection(radar.ground_reflection),
            clutter=replace(radar.clutter, road_gamma_db=road_db),
        )

    def weather_config(self) -> Weather:
        """The optical weather the LiDAR and camera see (``weather``, or the condition's)."""
        return self.condition.weather(self.weather)


@dataclass(frozen=True, eq=False)
class Sample:
    """One multi-modal frame (docs/notes/CONTRACTS.md).

    ``adc`` complex64 (n_chirp, n_sample, n_rx) in ADC counts, all Rx in profile order;
    ``image`` uint8 (H, W, 3); ``lidar_points`` float32 (P, 4) x, y, z, intensity in the radar
    frame; ``lidar_grid`` float32 (C, n_angle, n_range) polar pillars; ``boxes`` float32 (M, 7)
    (x, y, z, w, l, h, yaw); ``velocity`` float32 (M,) radial velocity of each box centre
    relative to the radar (m/s, positive = receding: the Doppler the radar measures,
    ``box_velocities``); ``ground_velocity`` float32 (M, 2) each car's velocity over ground
    (vx, vy) in m/s on the radar frame's axes (x forward, y left; a parked car is (0, 0));
    ``ego_speed_mps`` the radar's own speed along +x; ``source_frame`` the RADIal frame of
    the layout (-1 random);
    ``saturated`` how many ADC I/Q values clipped; ``ignore`` bool (M,) flags the boxes no
    sensor could observe (``observability``; the evaluation's DontCare), None where unknown
    (RADIal's labels).
    """

    adc: npt.NDArray[np.complex64]
    image: npt.NDArray[np.uint8]
    lidar_points: npt.NDArray[np.float32]
    lidar_grid: npt.NDArray[np.float32]
    boxes: npt.NDArray[np.float32]
    index: int
    split: str
    velocity: npt.NDArray[np.float32] = field(default_factory=lambda: np.zeros(0, np.float32))
    source_frame: int = -1
    saturated: int = 0
    ignore: npt.NDArray[np.bool_] | None = None
    ground_velocity: npt.NDArray[np.float32] | None = None
    ego_speed_mps: float = 0.0


class SyntheticDataset:
    """Map-style dataset of simulated frames; ``len(ds)`` and ``ds[i] -> Sample``.

    ``tx`` lists the Tx that transmit (ascending; None: all 12, the training data): a
    deployed radar with a Tx subset records the same scenes, camera images and LiDAR scans,
    and the same radar noise, with only those Tx's echoes in its ADC.
    """

    def __init__(
        self,
        profile: Profile | str | Path,
        split: str,
        seed: int = 0,
        size: int | None = None,
        config: SceneConfig | None = None,
        tx: Sequence[int] | None = None,
    ) -> None:
        if split not in SPLIT_IDS:
            raise ConfigError(f"split must be one of {SPLITS}, got {split!r}")
        if size is not None and size < 0:
            raise ConfigError(f"size must be >= 0, got {size}")
        self.profile = profile if isinstance(profile, Profile) else load_profile(profile)
        self.split = split
        self.seed = int(seed)
        self.config = config if config is not None else SceneConfig()
        # The Tx that transmit (None: all). Kept out of SceneConfig: the scenes, camera and
        # LiDAR are the same whichever Tx the radar runs, and the config names the caches.
        self.tx = None if tx is None else validate_tx(self.profile, tx)
        self._fov = float(np.max(np.abs(self.profile.angles)))
        self._frames: dict[int, npt.NDArray[np.float64]] = {}
        self._order = np.zeros(0, dtype=np.int64)
        if self.config.use_radial_labels:
            self._load_radial_frames()
            default = len(self._order)
        else:
            default = DEFAULT_SIZES[split]
        self.size = default if size is None else int(size)
        radar = self.config.radar_config()
        if radar.has_array_errors:
            # One radar instance per dataset seed: every split and frame is recorded with it.
            arr_rng = np.random.default_rng(np.random.SeedSequence([self.seed, _ARRAY_TAG]))
            self.array_errors: ArrayErrors | None = draw_array_errors(
                self.profile,
                arr_rng,
                radar.gain_error_db,
                radar.phase_error_deg,
                radar.position_error_m,
            )
        else:
            self.array_errors = None

    def calibrated_steering(self, rx: list[int] | None = None) -> npt.NDArray[np.complex64]:
        """Steering matrix (n_angle, n_tx * n_r) that knows this radar's channel errors
        (``hwconfig.array_errors.calibrated_steering_matrix``); the ideal one without errors."""
        errors = self.array_errors or ArrayErrors.ideal(self.profile)
        return calibrated_steering_matrix(self.profile, errors, rx=rx)

    def _load_radial_frames(self) -> None:
        from .radial_labels import read_label_csv

        path = find_radial_labels(self.config.radial_labels_path)
        if path is None:
            raise DataError(
                "use_radial_labels=True but no RADIal label CSV was found: pass "
                "radial_labels_path or set $DEEPERRADAR_RADIAL_LABELS"
            )
        table = read_label_csv(path)
        max_range = min(self.profile.max_range_m, self.config.max_range_m)
        for frame, boxes in table.frames.items():
            self._frames[frame] = boxes_in_radar_view(boxes, max_range, self._fov)
        frames = frames_of_split(np.fromiter(self._frames, dtype=np.int64), self.split)
        if len(frames) == 0:
            raise DataError(f"{path}: no labelled frames fall in split {self.split!r}")
        perm_rng = np.random.default_rng(np.random.SeedSequence([self.seed, SPLIT_IDS[self.split]]))
        self._order = frames[perm_rng.permutation(len(frames))]
        log.info("RADIal layouts: %d frames in split %s from %s", len(frames), self.split, path)

    def __len__(self) -> int:
        return self.size

    def scene(self, index: int) -> Scene:
        """The scene layout of sample ``index`` (what ``ds[index]`` renders)."""
        return self._scene(self._streams(index)[0], index)

    def _streams(self, index: int) -> list[np.random.Generator]:
        """The layout, radar, camera and LiDAR streams of sample ``index``."""
        return self._spawn(index)[:4]

    def _condition_streams(self, index: int) -> list[np.random.Generator]:
        """The condition's radar, camera and LiDAR streams: children 4-6 of the sample's
        sequence (the first four are ``_streams``', whatever the condition)."""
        return self._spawn(index)[4:]

    def _spawn(self, index: int) -> list[np.random.Generator]:
        if not 0 <= index < self.size:
            raise IndexError(f"index {index} out of range for a dataset of {self.size}")
        ss = np.random.SeedSequence([self.seed, SPLIT_IDS[self.split], int(index)])
        return [np.random.default_rng(s) for s in ss.spawn(7)]

    def _scene(self, rng: np.random.Generator, index: int) -> Scene:
        layout = self.config.layout_config()
        if self.config.use_radial_labels:
            frame = int(self._order[index % len(self._order)])
            return scene_from_boxes(rng, self._frames[frame], layout, source_frame=frame)
        fov = min(self._fov, self.config.camera.half_fov_rad)
        return random_scene(rng, layout, fov, self.profile.max_range_m)

    def _scan(
        self, scene: Scene, rng_lidar: np.random.Generator, rng_extra: np.random.Generator
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]]:
        """The LiDAR scan (P, 4) and the ignore flags (M,) it decides."""
        # The scan also decides which cars no sensor sees, so it runs (from its own stream,
        # the very points the LiDAR modality gets) even when the modality is off.
        cfg = self.config
        scan = condition_scan(
            scene, cfg.lidar, cfg.weather_config(), cfg.condition, rng_lidar, rng_extra
        )
        return scan, ignore_flags(scene, scan, cfg.camera)

    def labels(self, index: int) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]]:
        """The boxes (M, 7) and ignore flags (M,) of sample ``index`` (``ds[index].boxes``
        and ``.ignore``) without simulating the radar or rendering the camera."""
        index = int(index)
        if index < 0:
            index += self.size
        rng_layout, _, _, rng_lidar = self._streams(index)
        rng_extra = self._condition_streams(index)[2]
        scene = self._scene(rng_layout, index)
        return scene.boxes.astype(np.float32), self._scan(scene, rng_lidar, rng_extra)[1]

    def __getitem__(self, index: int) -> Sample:
        index = int(index)
        if index < 0:
            index += self.size
        rng_layout, rng_radar, rng_camera, rng_lidar = self._streams(index)
        extra = self._condition_streams(index)
        scene = self._scene(rng_layout, index)
        cfg, p, cond = self.config, self.profile, self.config.condition
        if "radar" in cfg.modalities:
            adc, saturated = simulate_radar(
                scene, p, rng_radar, cfg.radar_config(), cfg.weather, self.array_errors,
                self.tx, cond, extra[0],
            )  # fmt: skip
        else:
            adc, saturated = np.zeros((p.n_chirp, p.n_sample, p.n_rx), np.complex64), 0
        if "camera" in cfg.modalities:
            image = render_image(
                scene, cfg.camera, cfg.weather_config(), rng_camera, cond, extra[1]
            )
        else:
            image = np.zeros((cfg.camera.height, cfg.camera.width, 3), np.uint8)
        scan, ignore = self._scan(scene, rng_lidar, extra[2])
        points = scan if "lidar" in cfg.modalities else np.zeros((0, 4), np.float32)
        grid = polar_pillars(points, p)
        v_r = box_velocities(scene)  # (M,)
        return Sample(
            adc=adc,
            image=image,
            lidar_points=points,
            lidar_grid=grid,
            boxes=scene.boxes.astype(np.float32),
            index=index,
            split=self.split,
            velocity=v_r.astype(np.float32),
            source_frame=scene.source_frame,
            saturated=saturated,
            ignore=ignore,
            ground_velocity=scene.velocity.astype(np.float32).reshape(-1, 2),
            ego_speed_mps=float(scene.ego_speed_mps),
        )


def box_velocities(scene: Scene) -> npt.NDArray[np.float64]:
    """Radial velocity (M,) of each box centre relative to the radar, m/s, positive receding.

    The centre's line of sight (its x, y over its 3D range, as ``propagation.radial_velocity``
    takes it for each scatterer of the car) dotted with the car's velocity over ground less
    the ego's, ``(ego_speed_mps, 0)``: the Doppler of the car's echo, f_d = 2 v_r / lambda
    cycles per second, which the signal model (``hwconfig.physics``) puts at Doppler bin
    ``v_r / profile.velocity_bin_mps``.
    """
    centre = scene.boxes[:, :3]
    rel_v = scene.velocity - np.array([scene.ego_speed_mps, 0.0])  # (M, 2)
    dist = np.maximum(np.linalg.norm(centre, axis=1), 1e-6)
    v_r: npt.NDArray[np.float64] = np.einsum("mi,mi->m", centre[:, :2], rel_v) / dist  # (M,)
    return v_r
