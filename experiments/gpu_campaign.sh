#!/usr/bin/env bash
# Campaign invocations side by side on one GPU, in the background, with their results collected.
#
#   bash experiments/gpu_campaign.sh start NAME 'SCRIPT KEY=VALUE ...' [NAME '...' ...]
#   OUT=FOLDER bash experiments/gpu_campaign.sh sync [WAIT_S]
#   bash experiments/gpu_campaign.sh stop
#
# start: each NAME runs `python experiments/SCRIPT KEY=VALUE ...` (reproduce.py gets
#   work=runs/campaign/NAME, one work folder each, since a work folder holds one campaign) in its
#   own session (setsid), so it outlives the shell that started it (a device call that ends, a
#   closed terminal); its output goes to runs/campaign/NAME.log. Each process gets a share of the
#   GPU's memory (MEM_FRACTION, default 0.2) instead of JAX's 75 % preallocation, so several fit
#   on one card. A campaign's cells are one program each, and a program of a few runs leaves the
#   GPU partly idle, so independent invocations (e.g. one per method) side by side finish sooner
#   in total than one after another; each one skips cells that are already finished.
# sync: waits up to WAIT_S seconds (default 0) or until every started process has exited, then
#   copies the campaigns' small result folders (their out=, default experiments/results/
#   reproduction) and the logs to OUT, and prints, per NAME, whether it is running, its exit
#   status and its newest training step per cell (from the training folders' metrics.jsonl).
# stop: SIGTERM to every started process: a training in flight checkpoints and exits, resumable.
#
# Example: Table 1's hopper cells, one process per method:
#   for m in td3 td3_single expectrl auto; do set -- "$@" "$m" "reproduce.py table=1 envs=hopper methods=$m progress=false"; done
#   bash experiments/gpu_campaign.sh start "$@"
set -u
PY=${PY:-python}
ROOT=$(cd "$(dirname "$0")/.." && pwd)
DIR=$ROOT/runs/campaign
usage="usage: gpu_campaign.sh start NAME 'SCRIPT KEY=VALUE ...' [...] | OUT=FOLDER gpu_campaign.sh sync [WAIT_S] | gpu_campaign.sh stop"
[ $# -ge 1 ] || { echo "gpu_campaign.sh: no command given; $usage" >&2; exit 2; }
cmd=$1; shift
mkdir -p "$DIR"

alive() { local p; p=$(cat "$DIR/$1.pid" 2>/dev/null) && kill -0 "$p" 2>/dev/null; }

case "$cmd" in
  start)
    { [ $# -ge 2 ] && [ $(( $# % 2 )) -eq 0 ]; } || { echo "gpu_campaign.sh start: give NAME 'SCRIPT KEY=VALUE ...' pairs; $usage" >&2; exit 2; }
    while [ $# -gt 0 ]; do
      name=$1 line=$2; shift 2
      [[ "$name" =~ ^[A-Za-z0-9_.-]+$ ]] || { echo "gpu_campaign.sh: NAME '$name' must be letters, digits, _ . -" >&2; exit 2; }
      read -r -a words <<< "$line"
      script=${words[0]:-}
      [ -f "$ROOT/experiments/$script" ] || { echo "gpu_campaign.sh: experiments/$script does not exist" >&2; exit 2; }
      if alive "$name"; then echo "gpu_campaign.sh: $name is already running (pid $(cat "$DIR/$name.pid"))" >&2; continue; fi
      work=; [ "$script" != reproduce.py ] || work="work=$DIR/$name"  # one work folder (lock) each
      rm -f "$DIR/$name.rc"; echo "$line" > "$DIR/$name.cmd"
      (cd "$ROOT" && XLA_PYTHON_CLIENT_MEM_FRACTION=${MEM_FRACTION:-0.2} PYTHONUNBUFFERED=1 \
        setsid bash -c '"$1" "experiments/$2" "${@:3}"; echo $? > "'"$DIR/$name"'.rc"' _ \
        "$PY" "$script" "${words[@]:1}" $work > "$DIR/$name.log" 2>&1 < /dev/null &
        echo $! > "$DIR/$name.pid")
      echo "started $name (pid $(cat "$DIR/$name.pid")): $PY experiments/$line $work"
    done ;;
  sync)
    [ -n "${OUT:-}" ] || { echo "gpu_campaign.sh sync: OUT is not set; set OUT=FOLDER" >&2; exit 2; }
    wait_s=${1:-0}
    [[ "$wait_s" =~ ^[0-9]+$ ]] || { echo "gpu_campaign.sh sync: WAIT_S='$wait_s' is not a whole number of seconds" >&2; exit 2; }
    end=$((SECONDS + wait_s))
    while [ $SECONDS -lt $end ]; do
      any=0; for f in "$DIR"/*.pid; do [ -e "$f" ] && alive "$(basename "$f" .pid)" && any=1; done
      [ $any -eq 1 ] || break
      sleep 10
    done
    mkdir -p "$OUT/logs"
    for f in "$DIR"/*.pid; do
      [ -e "$f" ] || continue
      name=$(basename "$f" .pid)
      cp "$DIR/$name.log" "$OUT/logs/" 2>/dev/null
      if alive "$name"; then state=running; else state="exited rc=$(cat "$DIR/$name.rc" 2>/dev/null || echo '?')"; fi
      echo "== $name: $state"
      for m in "$DIR/$name"/*/*/metrics.jsonl; do
        [ -e "$m" ] || continue
        echo "   ${m#"$DIR/$name/"}: $(tail -n 1 "$m" | grep -o '"step": *[0-9]*' | head -n 1)"
      done
      tail -n 3 "$DIR/$name.log" | sed 's/^/   | /'
    done
    # the campaigns' out= folders (small files): each log names its own in its argv; default
    for o in $(grep -ho 'out=[^ ]*' "$DIR"/*.cmd 2>/dev/null | sort -u | sed 's/^out=//') experiments/results/reproduction; do
      src=$o; [ "${o#/}" != "$o" ] || src=$ROOT/$o
      dst=$OUT/${o#/}
      [ -d "$src" ] && mkdir -p "$dst" && cp -r "$src/." "$dst/"
    done
    nvidia-smi --query-gpu=name,utilization.gpu,memory.used --format=csv,noheader 2>/dev/null | sed 's/^/gpu: /' ;;
  stop)
    for f in "$DIR"/*.pid; do
      [ -e "$f" ] || continue
      name=$(basename "$f" .pid)
      alive "$name" && kill -TERM -- "-$(cat "$f")" 2>/dev/null && echo "stopped $name"
    done ;;
  *) echo "gpu_campaign.sh: unknown command '$cmd'; $usage" >&2; exit 2 ;;
esac
