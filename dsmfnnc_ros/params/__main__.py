"""``python -m dsmfnnc_ros.params [controller|sim_plant|can_bridge|rig_emulator]``: a schema's markdown table."""
import sys

from . import markdown_table, SCHEMAS

if __name__ == '__main__':
    for name in sys.argv[1:] or list(SCHEMAS):
        if name not in SCHEMAS:
            sys.exit(f'unknown schema {name!r}; one of {list(SCHEMAS)}')
        print(f'### {name}\n\n{markdown_table(SCHEMAS[name])}\n')
