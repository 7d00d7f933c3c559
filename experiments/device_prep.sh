#!/usr/bin/env bash
# Prepare, on this machine, what experiments/device_hand.sh needs on the GPU machine
# (python 3.12, jax 0.11 with CUDA, flax, optax, orbax there; no mujoco, no internet):
#   .whl/     mujoco, mujoco-mjx and their missing pure dependencies, cp312 wheels
#   .assets/  a copy of gymnasium-robotics' envs/assets (read through $GOALJAX_ASSETS)
# Both are ignored by git (.git/info/exclude) and travel with `carry: [".whl", ".assets"]`.
set -euo pipefail
cd "$(dirname "$0")/.."
for p in .whl .assets; do grep -qx "/$p/" .git/info/exclude 2>/dev/null || echo "/$p/" >> .git/info/exclude; done
rm -rf .whl && mkdir -p .whl
plat="--platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64"
for p in mujoco==4.0.1 mujoco-core==4.0.1 mujoco-mjx==3.17.0 glfw pyopengl trimesh tensorboardX; do
  # shellcheck disable=SC2086
  python -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp $plat -d .whl "$p"
done
src=$(python -c "import os, gymnasium_robotics as g; print(os.path.join(os.path.dirname(g.__file__), 'envs', 'assets'))")
rm -rf .assets && mkdir -p .assets
cp -r "$src"/{fetch,hand,stls,textures} .assets/
du -sh .whl .assets
