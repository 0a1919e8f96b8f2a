"""``python -m smc_tune.schemas``: write the shipped schema files again."""

from . import write_all

if __name__ == "__main__":
    write_all()
