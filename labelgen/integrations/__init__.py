"""Consumers for specific trainers.

* :mod:`labelgen.integrations.deptr`: the DepTR-MOT (D-FINE) trainer, fed from ``deptr-mot``
  shards instead of its online Video Depth Anything and SAM 2 calls (docs/deptr_trainer.md).
"""
