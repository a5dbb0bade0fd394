"""
Regenerate the parameter tables in README.md and docs/can.md from the schemas (one source of truth).

    python scripts/gen_docs_tables.py          # rewrite the files in place
    python scripts/gen_docs_tables.py --check  # exit 1 if a file is out of date (used by the tests)
"""
from pathlib import Path
import re
import sys

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def tables() -> dict:
    """Return {file: {marker key: markdown table}}."""
    from dsmfnnc_ros.params import SCHEMAS, markdown_table
    return {'README.md': {'controller-params': markdown_table(SCHEMAS['controller']),
                          'sim-params': markdown_table(SCHEMAS['sim_plant'])},
            'docs/can.md': {'can-bridge-params': markdown_table(SCHEMAS['can_bridge']),
                            'rig-emulator-params': markdown_table(SCHEMAS['rig_emulator'])}}


def render(text: str, blocks: dict, name: str) -> str:
    for key, table in blocks.items():
        pattern = re.compile(rf'(<!-- BEGIN {key} [^\n]*-->\n).*?(<!-- END {key} -->)', re.S)
        if not pattern.search(text):
            raise SystemExit(f'{name} has no BEGIN/END {key} markers')
        text = pattern.sub(lambda m: m.group(1) + table + '\n' + m.group(2), text)
    return text


def main() -> int:
    stale = []
    for name, blocks in tables().items():
        path = REPO / name
        old = path.read_text()
        new = render(old, blocks, name)
        if new != old:
            stale.append(name)
            if '--check' not in sys.argv:
                path.write_text(new)
    if stale and '--check' in sys.argv:
        print(f'parameter tables out of date in {", ".join(stale)}: run python scripts/gen_docs_tables.py')
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
