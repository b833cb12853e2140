#!/usr/bin/env bash
# Builds the documentation site into site/ with warnings as errors (`mkdocs build --strict`):
# the pages of docs/, the API reference from the docstrings (mkdocstrings) and the gallery,
# whose scripts (docs/gallery/plot_*.py) run now and draw its figures (mkdocs-gallery).
#
#   bash scripts/build-docs.sh              # venv .venv-docs: evs from this tree + the docs extra
#   bash scripts/build-docs.sh --no-install # use the venv as it is (evs and the extra installed)
#
# EVS_DOCS_VENV=DIR: the virtual environment to create (if missing) and use.
# EVS_WHEEL=FILE: install evs from this wheel instead of building it from the tree (needs no
# cargo; CI builds the site from its release wheel). Open site/index.html when it is done.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
venv=${EVS_DOCS_VENV:-$root/.venv-docs}
install=1
for arg in "$@"; do
    case $arg in
        --no-install) install=0 ;;
        *) echo "usage: bash scripts/build-docs.sh [--no-install]" >&2; exit 2 ;;
    esac
done
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
py=$venv/bin/python
if [ "$install" = 1 ]; then
    "$py" -m pip install --quiet --upgrade pip
    if [ -n "${EVS_WHEEL:-}" ]; then
        "$py" -m pip install --quiet "${EVS_WHEEL}[docs]"
    else
        "$py" -m pip install --quiet "$root[docs]"
    fi
fi
# The gallery's scripts import the installed evs (with its compiled core), not python/evs of
# the tree, which has no core in a clean clone: say so before mkdocs does, less clearly.
(cd "${TMPDIR:-/tmp}" && "$py" -c 'import evs; print("docs: evs", evs.__version__, "from", evs.__file__)')
NO_MKDOCS_2_WARNING=1 MPLBACKEND=Agg "$py" -m mkdocs build --strict --config-file "$root/mkdocs.yml"
echo "docs: built $root/site/index.html"
