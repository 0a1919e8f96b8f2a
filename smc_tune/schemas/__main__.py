"""``python -m smc_tune.schemas``: write the shipped schema files again; ``--doc``: print the field reference
(``docs/study-file.md``) instead."""

import sys

from . import reference_document, write_all

if __name__ == "__main__":
    if sys.argv[1:] == ["--doc"]:
        sys.stdout.write(reference_document())
    else:
        write_all()
