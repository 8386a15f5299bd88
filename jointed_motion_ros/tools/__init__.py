"""Tooling that is not the node: known-truth data, motion capture, test bags and the demo."""
