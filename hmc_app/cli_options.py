"""Where the command line takes its defaults: from the library, where each is written once.

A flag's default is the default of the configuration field or function parameter it sets
(`default_of(TrainConfig, "steps")`, `default_of(build_dataset, "rate")`), and its help text
shows it through argparse's ``%(default)s``, so neither the flag nor its help repeats the
number. Only light modules are read here (no torch, no MuJoCo), so `hmc --help` stays fast.
"""

from __future__ import annotations

import dataclasses
import inspect
import types
import typing
from collections.abc import Callable
from typing import Any

__all__ = ["default_of", "add_dataclass_options", "parse_dataclass", "split_names", "add_backend_options", "backend_of"]


def add_backend_options(parser) -> None:
    """--backend and --address: where the jobs run (`hmc_app.job_runner`); --workers is the
    command's own."""
    from hmc_app.job_runner import BACKENDS, Backend

    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default=default_of(Backend, "name"),
        help="where the jobs run: local worker processes, or Ray tasks (default %(default)s)",
    )
    parser.add_argument(
        "--address",
        default=default_of(Backend, "address"),
        metavar="ADDR",
        help="the Ray cluster to submit to (auto, or ray://HOST:10001); without it --backend ray starts a local "
        "Ray instance with --workers CPUs",
    )


def backend_of(args) -> Any:
    """The `Backend` of parsed --backend, --address and --workers."""
    from hmc_app.job_runner import Backend

    return Backend(args.backend, args.workers, args.address)


def split_names(text: str) -> list[str]:
    """The names of a comma-separated option value (``"wipe_table, lift_bottle"``), blanks
    dropped."""
    return [name.strip() for name in text.split(",") if name.strip()]


def default_of(source: type | Callable[..., Any], name: str) -> Any:
    """The default of field `name` of the dataclass `source`, or of parameter `name` of the
    function `source`. Raises `TypeError` if it has none (a programming error, not a
    user's)."""
    if isinstance(source, type) and dataclasses.is_dataclass(source):
        for f in dataclasses.fields(source):
            if f.name == name:
                if f.default is not dataclasses.MISSING:
                    return f.default
                if f.default_factory is not dataclasses.MISSING:
                    return f.default_factory()
                break
        raise TypeError(f"{source.__name__}.{name} has no default")
    param = inspect.signature(source).parameters.get(name)
    if param is None or param.default is inspect.Parameter.empty:
        raise TypeError(f"{getattr(source, '__name__', source)}() has no default for {name!r}")
    return param.default


_TYPES: tuple[type, ...] = (int, float, str)


def _option_type(config: type, name: str) -> tuple[type, tuple[Any, ...] | None]:
    """The command-line type of field `name` (Optional unwrapped) and, for a `Literal`, its
    values as the choices."""
    hint = typing.get_type_hints(config)[name]
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if typing.get_origin(hint) in (typing.Union, types.UnionType) and len(args) == 1:
        hint = args[0]
    if typing.get_origin(hint) is typing.Literal:
        values = typing.get_args(hint)
        return type(values[0]), values
    return hint, None


def add_dataclass_options(
    parser,
    config: type,
    helps: dict[str, str],
    *,
    metavars: dict[str, str] | None = None,
    required: tuple[str, ...] = (),
    exclude: tuple[str, ...] = (),
    prefix: str = "",
) -> None:
    """One ``--<prefix><field-name>`` option per field of the dataclass `config` (but those
    in `exclude`): its type and default are the field's (a bool is a switch), its help is
    ``helps[name]``, where ``%(default)s`` shows the default; a `Literal` field's values are
    its choices. `required` fields have no default. `parse_dataclass` reads the options back."""
    metavars = metavars or {}
    for f in dataclasses.fields(config):
        if f.name in exclude:
            continue
        flag = "--" + (prefix + f.name).replace("_", "-")
        if f.name not in helps:
            raise TypeError(f"{config.__name__}.{f.name}: no help text for {flag}")
        kind, literal_choices = _option_type(config, f.name)
        kw: dict[str, Any] = {"help": helps[f.name], "dest": prefix + f.name}
        if f.name in required:
            kw["required"] = True
        else:
            kw["default"] = default_of(config, f.name)
        if kind is bool:
            parser.add_argument(flag, action="store_true", **kw)
            continue
        if kind not in _TYPES:
            raise TypeError(f"{config.__name__}.{f.name}: type {f.type!r} has no command-line form")
        kw["type"] = kind
        if literal_choices is not None:
            kw["choices"] = literal_choices
        if f.name in metavars:
            kw["metavar"] = metavars[f.name]
        parser.add_argument(flag, **kw)


def parse_dataclass(config: type, args, *, exclude: tuple[str, ...] = (), prefix: str = "") -> Any:
    """The `config` dataclass of the options `add_dataclass_options` added (its validation
    runs as for any other construction; excluded fields keep their defaults)."""
    return config(
        **{f.name: getattr(args, prefix + f.name) for f in dataclasses.fields(config) if f.name not in exclude}
    )
