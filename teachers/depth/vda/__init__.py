"""Video Depth Anything: labelgen's own implementation of the network and its long-video inference.

The adapter module :mod:`teachers.depth.vda.adapter` (what the registry names) imports no torch;
the network is :class:`teachers.depth.vda.model.VideoDepthAnything` (``from teachers.depth.vda.model
import VideoDepthAnything``), in a model module that imports torch at the top (the rule in
:mod:`teachers.base`).
"""
