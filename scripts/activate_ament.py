"""Make a venv's ``bin/activate`` put the venv on ``AMENT_PREFIX_PATH`` (run by setup.sh).

``ros2 run <package> <exe>`` (ament_index) looks for packages in the prefixes listed in
``AMENT_PREFIX_PATH``; the venv is one (setup.sh installs the ament index and
``lib/<package>/`` into it). After ``. .venv/bin/activate`` the venv is first on that path
(once, however often activated), and ``deactivate`` restores the previous value.

Usage: ``python scripts/activate_ament.py <venv>/bin/activate``. Idempotent: a patched file
is recognised by its marker and left alone, so setup.sh runs this on every run (it also
patches a venv made before this step existed).
"""

from __future__ import annotations

import sys
from pathlib import Path

MARK = "# primitive_wbc: AMENT_PREFIX_PATH (scripts/activate_ament.py)"

#: at the top of ``deactivate``: restore the value from before the activation
RESTORE = f"""    {MARK}
    if [ -n "${{_OLD_AMENT_PREFIX_PATH+x}}" ] ; then
        if [ -n "$_OLD_AMENT_PREFIX_PATH" ] ; then
            AMENT_PREFIX_PATH="$_OLD_AMENT_PREFIX_PATH"
            export AMENT_PREFIX_PATH
        else
            unset AMENT_PREFIX_PATH
        fi
        unset _OLD_AMENT_PREFIX_PATH
    fi
"""

#: at the end of ``activate`` (``VIRTUAL_ENV`` is set by then)
EXPORT = f"""
{MARK}
_OLD_AMENT_PREFIX_PATH="${{AMENT_PREFIX_PATH:-}}"
case ":${{AMENT_PREFIX_PATH:-}}:" in
    *":$VIRTUAL_ENV:"*) ;;
    *) AMENT_PREFIX_PATH="$VIRTUAL_ENV${{AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}}" ;;
esac
export AMENT_PREFIX_PATH
"""

_DEACTIVATE = "deactivate () {\n"


def patch(activate: Path) -> bool:
    """Patch ``activate`` in place unless it is already; True if it was changed.

    Raises
    ------
    ValueError
        If the file has no (single) ``deactivate`` function: not a venv's activate script.
    """
    text = activate.read_text()
    if MARK in text:
        return False
    if text.count(_DEACTIVATE) != 1:
        raise ValueError(f"{activate}: no deactivate function (not a venv's activate script?)")
    activate.write_text(text.replace(_DEACTIVATE, _DEACTIVATE + RESTORE) + EXPORT)
    return True


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print(f"usage: {Path(__file__).name} <venv>/bin/activate", file=sys.stderr)
        return 2
    try:
        if patch(Path(args[0])):
            print(f"[setup] {args[0]}: exports AMENT_PREFIX_PATH with the venv")
    except (OSError, ValueError) as err:
        print(f"[setup] {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
