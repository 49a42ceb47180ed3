#!/bin/bash
# Before the GPU check: the pure-Python packages that the device machine's image lacks
# (gymnasium, pettingzoo and what they need; its torch, numba, numpy, pyyaml, tqdm, scipy,
# tensorboard and matplotlib are used as they are there) as wheels in .whl/, which git ignores
# and the device tool carries. Run here, from anywhere in the repository; needs the registry.
cd "$(dirname "$0")/../../.." || exit 1
grep -qx "/.whl/" .git/info/exclude 2>/dev/null || echo "/.whl/" >> "$(git rev-parse --git-common-dir)/info/exclude"
.venv/bin/python -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
    --implementation cp --platform manylinux2014_x86_64 -d .whl \
    gymnasium==1.4.0 pettingzoo==1.28.0 farama-notifications==0.0.6 cloudpickle==3.1.3 typing_extensions==4.16.0
ls .whl
