#!/usr/bin/env bash
# The GPU figures of issue 21 on a machine with a GPU, run as it is; nothing comes from the internet.
#
#     bash bench/gpu.sh [options of bench/gpu.py]   # < 8 min on one H100; JSON in $OUT/gpu.json
#     bash bench/gpu.sh --fetch-wheels              # beforehand, where the internet is: zarr's wheels in .whl/
#
# The device machines hold torch, numpy, OpenCV, Pillow and PyYAML, but neither this project nor
# zarr (the store) and its codecs. So `prism.*` is made importable from the checkout (links in a
# temporary folder, pyproject.toml's package-dir mapping), and where zarr is missing the wheels
# in .whl/ are installed beside them: fetch them with --fetch-wheels and carry the folder (the
# device tool's `carry: [".whl"]`). Without zarr only the maps section runs; the others record
# the import error.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
python="${PYTHON:-python3}"
# This project's versions; cp312 x86-64 wheels, the device machines' Python.
wheels=(zarr==3.1.6 numcodecs==0.16.6 donfig==0.8.1.post1 google-crc32c==1.9.1)

if [[ "${1:-}" == "--fetch-wheels" ]]; then
    if [[ -d .git ]] && ! grep -qx '/.whl/' .git/info/exclude 2>/dev/null; then
        echo '/.whl/' >> .git/info/exclude  # carried, never committed
    fi
    "$python" -m pip download --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
        --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
        -d .whl "${wheels[@]}"
    exit 0
fi

site="$(mktemp -d)"
trap 'rm -rf "$site"' EXIT
if ! "$python" -c "import prism.train" 2>/dev/null; then
    mkdir "$site/prism"
    for name in pipeline datasets samplers manifests train; do ln -s "$root/$name" "$site/prism/$name"; done
fi
export PYTHONPATH="$site${PYTHONPATH:+:$PYTHONPATH}"
if ! "$python" -c "import zarr" 2>/dev/null; then
    if compgen -G ".whl/*.whl" >/dev/null; then
        "$python" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target "$site" .whl/*.whl
    else
        echo "bench/gpu.sh: zarr is not importable and .whl/ holds no wheels, so only the maps section can run;" \
             "run 'bash bench/gpu.sh --fetch-wheels' where the internet is reachable and carry .whl" >&2
    fi
fi
export PYTHONUNBUFFERED=1
if [[ -n "${OUT:-}" ]]; then
    "$python" bench/gpu.py --device cuda "$@" 2>&1 | tee "$OUT/gpu.log"
else
    "$python" bench/gpu.py --device cuda "$@"
fi
