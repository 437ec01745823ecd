"""Only one thing pyproject.toml cannot say: the bundled scenes live in the top-level configs/
folder of the clone and are installed as pbf_cli/scenes/ (see pbf_cli/bundled.py)."""

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py


class build_py_with_scenes(build_py):
    def run(self):
        super().run()
        if self.editable_mode:  # an editable install reads configs/ where it is
            return
        root = Path(__file__).resolve().parent
        for src in sorted((root / "configs").rglob("*")):
            if src.is_file() and not src.name.startswith("."):
                dest = Path(self.build_lib, "pbf_cli", "scenes", src.relative_to(root / "configs"))
                self.mkpath(str(dest.parent))
                self.copy_file(str(src), str(dest))


setup(cmdclass={"build_py": build_py_with_scenes})
