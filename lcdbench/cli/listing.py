"""`lcdbench list [NAME]`: every plugin and protocol found, with its kind and origin; or one
plugin's parameters, defaults and meanings, read from its own declaration."""

from __future__ import annotations

import inspect
import json
from typing import Any

import click


PROTOCOL_NOTE = (
    "Viewpoint protocols T{t}_R{r}: the reference is each test sequence at its true poses; every query is a "
    "copy of its own frame seen from a perturbed viewpoint: dx and dy each uniform in [-t, t] metres, "
    "heading uniform in [-r, r] radians, drawn per frame from the protocol's seed. A match is correct "
    "within d_thresh_m of the query's true position. revisit: earlier frames outside the exclusion "
    "window are the references (revisit_T{t}_R{r}: seen from perturbed viewpoints). Any T{t}_R{r}, revisit_d{d}, revisit_ov{o} "
    "or revisit_T{t}_R{r} name works, not only the files listed. A family name runs all its protocols "
    "(bench --protocols sweep-heading); lcdbench report draws robustness curves for the sweeps."
)
#: Shown for a parameter its plugin does not document.
UNDOCUMENTED = "(undocumented)"


@click.command("list")
@click.argument("name", required=False)
def command(name: str | None) -> None:
    """List every descriptor, matcher and dataset plugin, and every protocol with what it means.

    With NAME (e.g. `lcdbench list scancontext`): that plugin's parameters (the keys `--set`
    takes) with their defaults and meanings, and for a descriptor its inputs, map spec and
    rotation invariance.
    """
    if name is not None:
        click.echo("\n\n".join(describe_plugin(info) for info in find_plugins(name)))
        return
    _list_all()


def find_plugins(name: str) -> list[Any]:
    """The registered plugins (PluginInfo) called `name`, of any kind; PluginError with the
    closest known name when there is none."""
    from ..errors import PluginError
    from ..registry import closest, list_plugins

    plugins = list_plugins()
    found = [p for p in plugins if p.name == name]
    if not found:
        known = sorted({p.name for p in plugins})
        raise PluginError(f"no descriptor, matcher or dataset named {name!r}{closest(name, known)}; "
                          f"`lcdbench list` shows them all")
    return found


def _value(v: Any) -> str:
    """A default as `--set KEY=VALUE` reads it (JSON), e.g. null, true, [32, 32]."""
    try:
        return json.dumps(v)
    except TypeError:
        return repr(v)


def parameter_rows(defaults: dict[str, Any], docs: dict[str, str]) -> list[tuple[str, str, str]]:
    """(parameter, default, meaning) of every default, '(undocumented)' where `docs` lacks it."""
    return [(key, _value(v), docs.get(key) or UNDOCUMENTED) for key, v in defaults.items()]


def _descriptor_lines(cls: Any) -> list[str]:
    from ..descriptor import Descriptor

    conf = dict(getattr(cls, "default_conf", {}) or {})
    inputs = cls.inputs_for(conf) if hasattr(cls, "inputs_for") else tuple(getattr(cls, "inputs", ()))
    by_conf = isinstance(cls, type) and issubclass(cls, Descriptor) and cls.inputs_for.__func__ is not Descriptor.inputs_for.__func__
    lines = [f"inputs: {', '.join(inputs) or '(none)'}" + (" (by default; its parameters choose)" if by_conf else "")]
    spec = getattr(cls, "map_spec", None)
    if spec is not None and hasattr(spec, "to_dict"):
        lines.append("map spec: " + ", ".join(f"{k}={_value(list(v) if isinstance(v, tuple) else v)}"
                                                for k, v in spec.to_dict().items()))
    invariant = bool(getattr(cls, "rotation_invariant", False))
    lines.append("rotation invariant: " + ("yes (--rotations skips it)" if invariant else "no"))
    return lines


def describe_plugin(info: Any) -> str:
    """What `lcdbench list NAME` prints for one plugin: kind, origin, docstring, descriptor
    facts, and its parameters (`default_conf` with `param_docs`; a dataset's `spec_options`)."""
    from tabulate import tabulate

    from ..registry import load

    cls = load(info.kind, info.name)
    blocks = [f"{info.kind} {info.name!r}: {info.target} (distribution {info.distribution})"]
    doc = inspect.getdoc(cls)
    if doc:
        blocks.append(doc)
    if info.kind == "descriptor":
        blocks.append("\n".join(_descriptor_lines(cls)))
    if info.kind == "dataset":
        defaults = getattr(cls, "spec_options", None)
        what = f"options (--dataset {info.name}:ARG,KEY=VALUE)"
    else:
        defaults = getattr(cls, "default_conf", None)
        flag = "--matcher-set" if info.kind == "matcher" else "--set"
        what = f"parameters ({flag} KEY=VALUE)"
    if defaults:
        rows = parameter_rows(dict(defaults), dict(getattr(cls, "param_docs", None) or {}))
        blocks.append(f"{what}:\n" + tabulate(rows, headers=["parameter", "default", "meaning"], tablefmt="github"))
    elif info.kind != "dataset":
        blocks.append("parameters: none")
    return "\n\n".join(blocks)


def _list_all() -> None:
    from tabulate import tabulate

    from ..protocol import available_families, available_protocols, load_protocol_file
    from ..registry import list_plugins

    rows = [(p.kind, p.name, p.distribution, p.target) for p in list_plugins()]
    click.echo(tabulate(rows, headers=["kind", "name", "distribution", "target"], tablefmt="github"))
    prows = []
    for name, path in available_protocols().items():
        p = load_protocol_file(path)
        prows.append((name, p.mode, p.translation_m, p.heading_rad, p.d_thresh_m, p.description, str(path)))
    click.echo("")
    click.echo(tabulate(prows, headers=["protocol", "mode", "T (m)", "R (rad)", "d_thresh (m)", "description", "file"],
                        tablefmt="github"))
    frows = [(f.name, f.axis or "", ", ".join(f.members), f.description, f.source)
             for f in available_families().values()]
    click.echo("")
    click.echo(tabulate(frows, headers=["family", "sweep axis", "protocols", "description", "file"], tablefmt="github"))
    click.echo("")
    click.echo(PROTOCOL_NOTE)
    click.echo("")
    click.echo("lcdbench list NAME: one plugin's parameters, defaults and meanings.")
