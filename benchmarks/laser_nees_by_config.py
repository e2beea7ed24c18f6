"""Mean NEES of a laser campaign with the configurations as the sampling unit.

The campaign's χ² band treats every identification as independent, but the identifications of
one configuration share its pallet (wear draw) and pose, so that band is too narrow. This
prints the mean NEES with a 95 % interval from the spread of the per-configuration means.

    python benchmarks/laser_nees_by_config.py CAMPAIGN.json   # a `forksight qualify laser
                                                               # --json` file, records kept
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict

import numpy as np


def by_config(doc: dict) -> tuple[float, float, int]:
    """(mean NEES, standard error over configurations, number of configurations)."""
    ids = doc.get("identifications")
    nees = doc["nees_campaign"].get("nees")
    if not ids or nees is None:
        raise SystemExit("needs the per-identification records (the committed JSON omits them)")
    groups: dict[tuple, list[float]] = defaultdict(list)
    for v, it in zip(nees, ids, strict=True):
        groups[(it["movement"], it["position"], it["orientation"], it["scans"])].append(v)
    means = np.array([np.mean(g) for g in groups.values()])
    sizes = np.array([len(g) for g in groups.values()])
    mean = float(np.sum(means * sizes) / sizes.sum())
    return mean, float(np.std(means, ddof=1) / np.sqrt(means.size)), int(means.size)


if __name__ == "__main__":
    m, se, k = by_config(json.loads(open(sys.argv[1]).read()))
    print(f"{k} configurations: mean NEES {m:.3f}, 95 % interval [{m - 1.96 * se:.3f}, "
          f"{m + 1.96 * se:.3f}] (3 = honest)")
