"""``python -m vascmesh.gui [FILE] [--port P] [--workdir DIR] [--host H]``: the same as ``vascmesh gui``."""

from vascmesh.cli import app

if __name__ == "__main__":
    import sys

    app(["gui", *sys.argv[1:]], prog_name="vascmesh")
