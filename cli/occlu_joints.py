"""`cmu-occlu map-joints`: which joint of a motion file's skeleton plays each canonical joint, and how it was found
(a built-in joint map, or the automatic humanoid mapping: by name or by its place in the hierarchy)."""
from __future__ import annotations

import json

import click

from cli.common import user_errors


@click.command("map-joints")
@click.argument("motion", type=click.Path(dir_okay=False))
@click.option("--retarget-map", default=None,
              help="As for generate: a skeleton family name, 'auto' (the automatic mapping even where a built-in "
                   "map fits) or a YAML joint map. Default: a built-in map if one names the skeleton, else 'auto'.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@user_errors
def map_joints(motion, retarget_map, as_json):
    """Show how MOTION's skeleton is mapped onto the canonical (CMU) joints before retargeting."""
    from occlu.formats import load_motion
    from occlu.motion.retarget import source_joint_map
    from occlu.motion.retarget_maps import CANONICAL

    m = load_motion(motion)
    family, joints, reference, auto = source_joint_map(m.skeleton, retarget_map, motion)
    if as_json:
        doc = {"file": str(motion), "joints_in_file": m.skeleton.num_joints, "family": family,
               "reference": reference, "map": dict(joints)}
        if auto is not None:
            doc.update(auto.to_json())
        click.echo(json.dumps(doc, indent=2))
        return
    how = "automatic humanoid mapping" if family == "auto" else (
        "YAML joint map" if family == "custom" else f"built-in map {family!r}")
    click.echo(f"{motion}: {m.skeleton.num_joints} joints, {how}")
    if auto is not None:
        click.echo(auto.report())
        return
    width = max(len(c) for c in joints)
    for c in CANONICAL:
        if c in joints:
            click.echo(f"{c:<{width}}  {joints[c]}")
    missing = [c for c in CANONICAL if c not in joints]
    if missing:
        click.echo("not placed: " + ", ".join(missing))
