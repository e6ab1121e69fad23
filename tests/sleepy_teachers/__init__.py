"""Stand-in teachers for tests that need a run of predictable length (tests/labelgen/test_failures.py).

A package (not a loose module) so that ``labelgen run`` can name its classes by module path,
``--segmenter sleepy_teachers.segment:SleepySegmenter:seconds=0.05``: the child process finds it
through ``PYTHONPATH=tests``.
"""
