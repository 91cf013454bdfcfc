"""Datasets: the synthetic multi-modal simulator and the RADIal readers (numpy only)."""

from .boxes import box_corners, box_faces, points_in_boxes, ray_box_intersect, visible_faces
from .camera import CameraConfig, project_boxes, project_points, render_image
from .layouts import random_scene
from .lidar import LidarConfig, polar_pillars, scan_lidar
from .radar_scene import RadarSceneConfig, scene_scatterers, simulate_radar
from .radial import RadialDataset
from .radial_labels import LabelTable, read_label_csv, read_sequence_index
from .radial_sensors import LaserMount, parse_rec
from .radial_sync import RadialRecording, RadialSequence
from .scenes import LayoutConfig, Scene, find_radial_labels, scene_from_boxes
from .synthetic import Sample, SceneConfig, SyntheticDataset
from .weather import Weather

__all__ = [
    "CameraConfig",
    "LabelTable",
    "LaserMount",
    "LayoutConfig",
    "LidarConfig",
    "RadarSceneConfig",
    "RadialDataset",
    "RadialRecording",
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
    "read_sequence_index",
    "render_image",
    "scan_lidar",
    "scene_from_boxes",
    "scene_scatterers",
    "simulate_radar",
    "visible_faces",
]
