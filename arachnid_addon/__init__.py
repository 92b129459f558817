# SPDX-License-Identifier: GPL-3.0-or-later
"""Arachnid add-on: registers the settings, operators, panel and per-frame handler in order.

The Blender modules are imported inside ``register`` so that ``arachnid_addon.sim`` (the pure core)
can be imported without loading any of the Blender shell.
"""


def _modules():
    from . import handler, operators, properties, ui

    return (properties, operators, ui, handler)


def register() -> None:
    for module in _modules():
        module.register()


def unregister() -> None:
    for module in reversed(_modules()):
        module.unregister()
