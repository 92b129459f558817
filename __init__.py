# SPDX-License-Identifier: GPL-3.0-or-later
"""Arachnid: the extension's entry point; the add-on itself lives in ``arachnid_addon``."""

from .arachnid_addon import register, unregister

__all__ = ["register", "unregister"]
