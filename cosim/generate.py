"""Write the generated C files the native build compiles (``python -m cosim.generate``): the FMUs'
variable tables, generated from their Python tables (:func:`plant_fmu.build.generated_sources`,
:func:`ihmpc_fmu.native.fmu.generated_sources`) into ``c/generated/`` beside each model.  They are
checked in, so that the build at install needs no Python package beyond its build backend; a test
checks they are current.  Rerun after changing a variable table, then reinstall (``pip install -e .``)."""

from __future__ import annotations

import sys
from pathlib import Path


def generated_files() -> dict[Path, str]:
    """Path -> the text it must hold."""
    from ihmpc_fmu.native import fmu as native
    from plant_fmu import build as plant

    out = {plant.GENERATED_DIR / name: text for name, text in plant.generated_sources().items()}
    out.update({native.GENERATED_DIR / name: text for name, text in native.generated_sources().items()})
    return out


def main(argv=None) -> int:
    for path, text in generated_files().items():
        if not path.is_file() or path.read_text() != text:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
