"""The setuptools hook of evopt's build (the rest is in pyproject.toml): the problem zoo, problems/ at the
top of the repository, ships inside the package as evopt/problems, so that ``evopt zoo run`` works from
an installed wheel as in a checkout."""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py


class BuildWithZoo(build_py):
    def run(self) -> None:
        super().run()
        zoo = Path(__file__).resolve().parent / "problems"
        if zoo.is_dir():
            shutil.copytree(zoo, Path(self.build_lib) / "evopt" / "problems", dirs_exist_ok=True,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))


setup(cmdclass={"build_py": BuildWithZoo})
