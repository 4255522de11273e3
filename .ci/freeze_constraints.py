"""Rewrite constraints.txt from the active environment: jaxnav's dependencies with the CI extras,
followed transitively (markers evaluated here), pinned to the installed versions."""

import importlib.metadata as md
import platform
import re
import sys

try:
    from packaging.requirements import Requirement
except ImportError:  # pip's own copy
    from pip._vendor.packaging.requirements import Requirement

EXTRAS = {"dev", "sb3", "deploy", "tb"}


def norm(name):
    return re.sub(r"[-_.]+", "-", name).lower()


dists = {norm(d.metadata["Name"]): d for d in md.distributions()}
wanted, todo = {}, [("jaxnav", EXTRAS)]
while todo:
    name, extras = todo.pop()
    key = norm(name)
    if key not in dists or (key in wanted and extras <= wanted[key]):
        continue
    wanted[key] = wanted.get(key, set()) | extras
    for text in dists[key].requires or []:
        req = Requirement(text)
        if req.marker is None or any(req.marker.evaluate({"extra": e}) for e in extras | {""}):
            todo.append((req.name, set(req.extras)))
wanted.pop("jaxnav", None)
pins = (f"{dists[k].metadata['Name']}=={dists[k].version}" for k in wanted)
lines = sorted(pins, key=str.lower)
head = (
    f"# The versions CI passed with (Python {platform.python_version()}, {sys.platform}): "
    "jaxnav's\n"
    f"# dependencies with the extras {','.join(sorted(EXTRAS))}. Written by `.ci/run --freeze`;\n"
    "# `.ci/run` says how to refresh it.\n"
)
with open("constraints.txt", "w") as f:
    f.write(head + "".join(line + "\n" for line in lines))
print(f"constraints.txt: {len(lines)} pins")
