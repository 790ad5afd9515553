"""Thin Typer entry points, one per pipeline stage; ``hrp-pipeline <stage>`` runs them."""
