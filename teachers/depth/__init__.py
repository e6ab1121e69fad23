"""Depth teachers: Video Depth Anything (``vda``), Depth Anything V2, any transformers depth
checkpoint (``hf-depth``), and the stand-ins ``file`` and ``groundplane``."""
