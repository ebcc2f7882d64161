"""The thesis' published numbers (Tables 5.1 and 5.2), which reports print beside a study's.

Rows: scenario name as used by the canal formulation; columns: pools 1..7. Values
as printed in the thesis (mean over 50 runs of 2000 s, C/GMRES). The canal offers
them through :meth:`~mpcbench.formulations.canal.CanalFormulation.reference_tables`.
"""

from __future__ import annotations

from mpcbench.problem import ReferenceTable

TABLE_5_1 = {
    "violation_pct": {
        "none": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        "1S": [0.185, 0.001, 2e-12, 7e-06, 4e-4, 2e-05, 1e-4],
        "2S": [3e-4, 2e-11, 0.0, 7e-15, 0.0, 0.024, 0.249],
        "1SA": [0.0, 0.0, 0.0, 0.0, 0.0, 0.022, 0.413],
        "2SA": [0.0, 0.0, 0.0, 0.0, 0.0, 2e-06, 0.038],
    },
    "mae": {
        "none": [0.264, 0.460, 0.555, 0.600, 0.578, 0.478, 0.278],
        "1S": [0.495, 0.620, 0.719, 0.670, 0.693, 0.590, 0.537],
        "2S": [0.375, 0.550, 0.640, 0.664, 0.6822, 0.550, 0.371],
        "1SA": [5.282, 6.433, 6.496, 6.247, 5.387, 3.140, 0.766],
        "2SA": [1.455, 3.205, 3.566, 3.385, 2.866, 1.708, 0.519],
    },
}

TABLE_5_2 = {
    "violation_pct": {
        "none": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        "1S": [0.198, 0.006, 0.006, 0.034, 0.469, 0.354, 0.441],
        "1SA": [0.0, 0.0, 0.0, 0.003, 0.920, 3e-07, 0.037],
        "2SA": [0.611, 0.272, 0.301, 0.616, 1.049, 0.092, 0.214],
    },
    "mae": {
        "none": [0.489, 0.330, 0.312, 0.486, 0.448, 0.429, 0.535],
        "1S": [0.535, 0.422, 0.476, 0.720, 0.638, 0.532, 0.660],
        "1SA": [3.966, 5.055, 4.319, 1.735, 0.829, 3.896, 1.131],
        "2SA": [2.518, 2.818, 1.853, 1.525, 0.700, 1.120, 0.641],
    },
}

#: what the thesis' violation column measures, as far as its numbers tell
VIOLATION_NOTE = ("the thesis' \"Mean constraint violations [%]\" is evidently the mean "
                  "predicted violation probability, a continuous quantity (entries such as "
                  "2e-12 % lie far below one sample in 50 × 2000)")


def _tables(label: str, table: dict[str, dict[str, list[float]]]) -> dict[str, ReferenceTable]:
    title = f"Thesis {label} (C/GMRES, 50 runs)"
    notes = {"violation_pct": VIOLATION_NOTE}
    return {metric: ReferenceTable(title=title, source="thesis (C/GMRES)", rows=rows,
                                   note=notes.get(metric, ""))
            for metric, rows in table.items()}


#: network preset -> metric -> published table
PUBLISHED: dict[str, dict[str, ReferenceTable]] = {
    "1d": _tables("Table 5.1", TABLE_5_1), "2d": _tables("Table 5.2", TABLE_5_2)}
