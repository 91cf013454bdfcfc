"""Datasets: the synthetic multi-modal simulator and the RADIal readers (numpy only)."""

from .boxes import box_corners, box_faces, points_in_boxes, ray_box_intersect, visible_faces
from .camera import CameraConfig, project_boxes, project_points, render_image
from .lidar import LidarConfig, polar_pillars, scan_lidar
from .radar_scene import RadarSceneConfig, scene_scatterers, simulate_radar
from .radial import LabelTable, RadialSequence, parse_rec, read_label_csv
from .scenes import LayoutConfig, Scene, find_radial_labels, random_scene, scene_from_boxes
from .synthetic import Sample, SceneConfig, SyntheticDataset
from .weather import Weather

__all__ = [
    "CameraConfig",
    "LabelTable",
    "LayoutConfig",
    "LidarConfig",
    "RadarSceneConfig",
    "RadialSequence",
    "Sample",
    "Scene",
    "SceneConfig",
    "SyntheticDataset",
    "Weather",
    "box_corners",
    "box_faces",
    "find_radial_labels",
    "parse_rec",
    "points_in_boxes",
    "polar_pillars",
    "project_boxes",
    "project_points",
    "random_scene",
    "ray_box_intersect",
    "read_label_csv",
    "render_image",
    "scan_lidar",
    "scene_from_boxes",
    "scene_scatterers",
    "simulate_radar",
    "visible_faces",
]
