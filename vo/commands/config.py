"""``kartvo config show [--preset P] [--config F] [--set section.key=value]``: the effective
settings of every config section as TOML.

The output is a config file of the scheme every command reads (:mod:`vo.settings`): write it with
``-o FILE.toml``, edit it, and give it back as ``--config FILE.toml``. Values that differ from a
dataclass default carry a ``# default ...`` comment; sections whose package is not installed are
listed as comments.
"""

from __future__ import annotations

import sys
from pathlib import Path

from vo.cliutil import (
    add_config_options,
    add_overwrite_option,
    apply_common,
    make_parser,
    settings_from_args,
)
from vo.errors import VOError

SETTINGS_HEAD = "# kartvo settings"  # first line of every file `config show -o` writes

USAGE = """usage: kartvo config show [--preset P] [--config FILE.toml] [--set SECTION.KEY=VALUE]
                          [--section NAME] [-o OUT.toml]
       kartvo config presets

  show      print the effective settings of every section as TOML
  presets   list the preset names and their files"""


def _show(argv: list[str]) -> int:
    from vo import settings as S

    p = make_parser("config show", "Print the effective settings (defaults < --preset < "
                    "--config < --set) of every config section as TOML.")
    add_config_options(p, None, presets=True, preset_names=S.preset_names())
    p.add_argument("--section", action="append", default=[], metavar="NAME",
                   help=f"only this section (repeatable): {', '.join(S.section_targets())}")
    p.add_argument("-o", "--out", help="write the TOML here instead of printing it")
    add_overwrite_option(p)
    args = p.parse_args(argv)
    apply_common(args)
    if args.out is not None:
        from vo.fileio import check_output_file, starts_with

        # a folder, a missing parent, or one of the config files read: an error before work
        check_output_file(args.out, "-o", inputs=[*args.config,
                                                  args.preset if args.preset and
                                                  Path(args.preset).suffix else None],
                          overwrite=args.overwrite, replaceable=starts_with(SETTINGS_HEAD),
                          kind="settings file")
    targets = S.section_targets()
    for name in args.section:
        S.section_class(name)          # unknown names are an error
    wanted = args.section or list(targets)
    st = settings_from_args(args)
    configs = {}
    missing = []
    for name in wanted:
        if S.section_class(name) is None:
            missing.append(name)
        else:
            configs[name] = st.build(name)
    head = [SETTINGS_HEAD + ": defaults"
            + (f" < preset {args.preset}" if args.preset else "")
            + "".join(f" < {c}" for c in args.config)
            + (" < --set" if args.set else "")]
    head += [f"# [{n}]: not installed ({targets[n]})" for n in missing]
    text = "\n".join(head) + "\n\n" + S.to_toml(configs)
    if args.out is not None:
        from vo.fileio import atomic_write_text

        atomic_write_text(args.out, text)
        print(f"kartvo config: {len(configs)} sections -> {args.out}")
    else:
        sys.stdout.write(text)
    return 0


def _presets(argv: list[str]) -> int:
    from vo import settings as S

    p = make_parser("config presets", "List the settings presets (files in each package's "
                    "presets folder).")
    apply_common(p.parse_args(argv))
    dirs = S.preset_dirs()
    for name in S.preset_names():
        files = [str(d / f"{name}.toml") for d in dirs.values() if (d / f"{name}.toml").is_file()]
        print(f"{name:<10} {', '.join(files)}")
    return 0


COMMANDS = {"show": _show, "presets": _presets}


def main(argv: list[str]) -> int:
    argv = list(argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0 if argv else 2
    if argv[0].startswith("-"):                 # `kartvo config --set ...` means show
        argv = ["show", *argv]
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        raise VOError(f"unknown config command {name!r} (expected show or presets)")
    return COMMANDS[name](rest)

