import sys

from cranegw.cli.main import entry

sys.exit(entry())
