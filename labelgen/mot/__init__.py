"""MOT-format dataset ingestion: discovery, seqinfo.ini, gt.txt, frames."""

from labelgen.mot.boxes import Boxes, BoxFilter, MOT_CLASSES
from labelgen.mot.check import check_images
from labelgen.mot.discover import discover, read_seqmap
from labelgen.mot.images import load_rgb
from labelgen.mot.seqinfo import SeqInfo, read_seqinfo
from labelgen.mot.sequence import Frame, Problem, Sequence

__all__ = [
    "Boxes",
    "BoxFilter",
    "Frame",
    "MOT_CLASSES",
    "Problem",
    "SeqInfo",
    "Sequence",
    "check_images",
    "discover",
    "load_rgb",
    "read_seqinfo",
    "read_seqmap",
]
