"""`chadet-viz info`: model configuration, parameter counts and library versions."""
from __future__ import annotations

import typer
from rich.console import Console
from rich.table import Table

from chadet_core import installed_version
from chadet_viz.commands.common import World
from chadet_viz.errors import user_errors


def parameter_table(model) -> list[tuple[str, int]]:
    """(module name, parameter count) for each top-level module of the network."""
    return [(name, sum(p.numel() for p in module.parameters())) for name, module in model.named_children()]


@user_errors
def info(
    domain: World = typer.Option(World.street, "--domain", help="Network preset: street (outdoor LiDAR, KITTI-like) or "
                                                                "room (indoor, NYUv2/VOID-like)."),
) -> None:
    """Print the CHADET configuration, parameters per module and library versions."""
    from chadet_core.datasets import DOMAIN_OF_WORLD
    from chadet_core.model import Chadet, ChadetConfig

    config = ChadetConfig.for_domain(DOMAIN_OF_WORLD[domain.value])
    model = Chadet(config)
    console = Console()
    cfg = Table(title="ChadetConfig", show_header=False)
    for key, value in config.to_dict().items():
        cfg.add_row(key, str(value))
    console.print(cfg)
    params = Table(title="Parameters")
    params.add_column("module")
    params.add_column("parameters", justify="right")
    rows = parameter_table(model)
    for name, count in rows:
        params.add_row(name, f"{count:,}")
    params.add_row("total", f"{sum(c for _, c in rows):,}", style="bold")
    console.print(params)
    versions = Table(title="Libraries", show_header=False)
    for package in ("torch", "rerun-sdk", "open3d", "numpy", "opencv-python-headless"):
        versions.add_row(package, installed_version(package) or "not installed")
    console.print(versions)
