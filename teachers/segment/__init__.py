"""Box-prompted segmenters: SAM 2.1 and EdgeTAM (``sam2``, ``edgetam``), and the stand-ins
``box``, ``ellipse``, ``grabcut``, ``occluder`` and ``file`` (with its mask codecs)."""
