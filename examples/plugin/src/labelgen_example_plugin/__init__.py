"""An example labelgen teacher plugin (see README.md).

Nothing here is imported by labelgen until one of its teachers is used or listed: the entry
points in pyproject.toml tell labelgen each teacher's role, name and class.
"""

__version__ = "0.1.0"
