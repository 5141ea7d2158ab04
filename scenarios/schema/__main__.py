"""``python -m scenarios.schema [--check]``: write (or check) scenario.schema.json from scenarios/format.py."""

import sys

from scenarios.format import schema_main

raise SystemExit(schema_main(sys.argv[1:]))
