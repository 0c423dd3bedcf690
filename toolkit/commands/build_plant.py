"""``toolkit.commands.build_plant``: where the ``build-plant`` command's helpers were imported
from before the command moved into the package that contributes it
(``ModelPackage.subcommands["build-plant"]``); names are looked up in that package's module."""

from __future__ import annotations

from toolkit.packages import forwarding_getattr

COMMAND = "build-plant"

__getattr__ = forwarding_getattr(__name__, lambda packages: [
    pkg.subcommands[COMMAND] for pkg in packages if COMMAND in pkg.subcommands])
