"""``python -m labelgen``: the ``labelgen`` command."""

from labelgen.cli import main

if __name__ == "__main__":
    main(prog_name="labelgen")
