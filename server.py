"""Start the hvfc_viewer web app: `python server.py [--scenario F] [--host H] [--port P]`."""

import sys

from hvfc_viewer.cli import main

if __name__ == "__main__":
    sys.exit(main(["serve", *sys.argv[1:]]))
