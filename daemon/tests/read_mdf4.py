#!/usr/bin/env python3
"""Reads an MDF 4 file with asammdf and prints it as JSON for daemon/tests/mdf4.rs.

Usage: read_mdf4.py FILE.mf4

Output: {"version": "4.11", "groups": [{"channels": [{"name", "unit", "master", "samples",
"first", "last", "sum"}, ...]}, ...]} with groups and channels in file order; `sum` is the
exactly rounded sum of the channel's values (math.fsum), `first`/`last` null for no samples.
"""

import json
import math
import sys

try:
    from asammdf import MDF
except ImportError as error:
    sys.exit(f"asammdf is not installed ({error}): pip install asammdf")


def channel(mdf, group, index, name, unit):
    values = mdf.get(group=group, index=index).samples.tolist()
    return {
        "name": name,
        "unit": unit,
        "master": mdf.masters_db.get(group) == index,
        "samples": len(values),
        "first": values[0] if values else None,
        "last": values[-1] if values else None,
        "sum": math.fsum(values),
    }


def main(path):
    mdf = MDF(path)
    groups = [
        {
            "channels": [
                channel(mdf, g, i, c.name, c.unit)
                for i, c in enumerate(group.channels)
            ]
        }
        for g, group in enumerate(mdf.groups)
    ]
    json.dump({"version": mdf.version, "groups": groups}, sys.stdout)
    print()


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
