"""Synthetic stereo training data: layered planar scenes with exact GT and occlusion labels."""

from orstereo_ros.synth.occlusion import occlusion_from_disparities, out_of_view_mask
from orstereo_ros.synth.photometric import PhotometricConfig
from orstereo_ros.synth.render import Layer, RenderConfig, SyntheticPair, render_layers, render_pair

__all__ = ['Layer', 'PhotometricConfig', 'RenderConfig', 'SyntheticPair',
           'occlusion_from_disparities', 'out_of_view_mask', 'render_layers', 'render_pair']
