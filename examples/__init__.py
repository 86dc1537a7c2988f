"""The example scenarios, airframes and sequences, shipped as package data.

Installed, this folder is the package ``sailplane_examples`` (``pyproject.toml`` maps it);
:mod:`protocols.data` finds the files in it. It holds no code.
"""
