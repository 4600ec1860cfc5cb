"""``eliot config METHOD``: print every setting of an odometry method, as YAML.

The output is :func:`eliot_lo.odometry.registry.default_settings` (what ``eliot odometry
--method METHOD`` runs with when no ``--config`` and no flag is given: one CPU thread, a
learned method with the shipped weights) after one comment line. Saved to a file, it is
a settings file that ``eliot odometry --method METHOD --config FILE`` accepts back and
resolves to the same settings; edit what differs, or keep only that (a file need not name
every setting).
"""

from __future__ import annotations

from typing import Annotated

import typer


def config(
    method: Annotated[
        str, typer.Argument(help="eliot, icp_pt2pt, icp_pt2pl, gicp, kiss_icp, eliot_gicp or eliot_kiss.")
    ],
) -> int:
    """Print a method's full default settings as YAML (a file --config accepts back)."""
    import yaml

    from eliot_lo.odometry.registry import default_settings, method_name

    name = method_name(method)
    text = yaml.safe_dump(default_settings(name), sort_keys=False)
    typer.echo(f"# settings of method {name}: eliot odometry DATA --method {name} --config THIS_FILE\n{text}", nl=False)
    return 0
