"""What the offline bag commands (identify, validate, systematic) share on their command
line: the --trust-data-file help, the bag check's lines on stderr, and their path arguments
checked before the work (files.py: one line, not a traceback)."""
import sys

from .. import files
from .result_files import checked_document


TRUST_HELP = ("read a bag whose metadata.yaml disagrees with its data file as the data file "
              "says, with a warning (default: refuse it)")


def print_checked(prog, checked):
    """What the bag check said (open_bag), on stderr, one line each."""
    for line in checked:
        print(f"{prog}: {line}", file=sys.stderr)


def command_paths(a, schema):
    """Check --out (writable, not a foreign file) and --compare (a whole result of `schema`,
    result_files.py) before the work; returns the --compare document (or None). Raises
    OrthocalError."""
    if a.out:
        files.output_file(a.out, "--out", kind=schema)
    if not a.compare:
        return None
    files.input_file(a.compare, "--compare")
    return checked_document(a.compare, f"--compare {a.compare}", (schema,))   # whole file
