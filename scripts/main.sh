#!/usr/bin/env bash
# The main job on the built-in default example. Extra arguments go to `jaxscore`.
source "$(dirname "$0")/env.sh"
if [ "$#" -eq 0 ]; then set -- sweep all --out out; fi
exec jaxscore "$@"
