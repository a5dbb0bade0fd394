"""Regenerate the parameter tables in README.md from the schemas (one source of truth).

    python scripts/gen_docs_tables.py          # rewrite README.md in place
    python scripts/gen_docs_tables.py --check  # exit 1 if README.md is out of date (used by the tests)
"""
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def tables() -> dict:
    from dsmfnnc_ros.controller_node import NODE_PARAMS
    from dsmfnnc_ros.params import CONTROLLER_PARAMS, markdown_table
    from sim_plant_node.node import SIM_PARAMS
    return {'controller-params': markdown_table(CONTROLLER_PARAMS + NODE_PARAMS),
            'sim-params': markdown_table(SIM_PARAMS)}


def render(text: str) -> str:
    for key, table in tables().items():
        pattern = re.compile(rf'(<!-- BEGIN {key} [^\n]*-->\n).*?(<!-- END {key} -->)', re.S)
        if not pattern.search(text):
            raise SystemExit(f'README.md has no BEGIN/END {key} markers')
        text = pattern.sub(lambda m: m.group(1) + table + '\n' + m.group(2), text)
    return text


def main() -> int:
    path = REPO / 'README.md'
    old = path.read_text()
    new = render(old)
    if '--check' in sys.argv:
        if new != old:
            print('README.md parameter tables are out of date: run python scripts/gen_docs_tables.py')
            return 1
        return 0
    path.write_text(new)
    return 0


if __name__ == '__main__':
    sys.exit(main())
