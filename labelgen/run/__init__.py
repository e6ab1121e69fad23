"""The run layer: a configuration, the shards on disk, one sequence's job, and where jobs run.

``config`` (what decides a shard's content, and how a run goes) -> ``freshness`` (what is on disk)
-> ``job`` (one sequence: lock, decide, label, result; it knows no executor) -> ``split`` (a job
array's share) -> ``executor`` / ``ray`` (where jobs run) -> ``driver`` (a whole dataset). The
arrows point that way only; :mod:`labelgen.pipeline` is the facade a notebook calls.
"""
