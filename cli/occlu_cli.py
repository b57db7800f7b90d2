"""`cmu-occlu`: the dataset generator's front door. Each subcommand lives in its own module under cli/ and is
registered here; modules are imported lazily so `cmu-occlu --help` stays fast."""
from __future__ import annotations

import click

from cli.common import LazyGroup

# subcommand name -> "module:function" (a click.Command)
COMMANDS = {
    "generate": "cli.occlu_generate:generate",
    "info": "cli.occlu_generate:info",
    "stats": "cli.occlu_stats:stats",
    "kl-select": "cli.occlu_klselect:kl_select",
    "sample-rigs": "cli.occlu_klselect:sample_rigs",
    "calibrate": "cli.occlu_calibrate:calibrate",
    "oversample": "cli.occlu_oversample:oversample",
    "export": "cli.occlu_export:export",
    "render": "cli.occlu_render:render",
    "view": "cli.occlu_view:view",
    "convert-smpl": "cli.occlu_smpl:convert_smpl_cmd",
    "map-joints": "cli.occlu_joints:map_joints",
}


@click.group(cls=LazyGroup, commands=COMMANDS)
@click.version_option(package_name="cmu-occlu")
def main():
    """Ray-traced marker occlusion for optical motion-capture training data."""


if __name__ == "__main__":
    main()
