#!/usr/bin/env bash
# Campaign invocations queued in the background on one GPU, with their results collected.
#
#   bash experiments/gpu_campaign.sh start NAME 'SCRIPT KEY=VALUE ...' [NAME '...' ...]
#   OUT=FOLDER [ARCHIVE=1] bash experiments/gpu_campaign.sh sync [WAIT_S]
#   bash experiments/gpu_campaign.sh stop
#
# start: one background process session (setsid), which outlives the shell that started it (a
#   remote call that ends, a closed terminal), runs `python experiments/SCRIPT KEY=VALUE ...` for
#   each NAME, one after another (processes sharing a GPU time-slice it: three trainings at once
#   each ran ~5x slower than alone, docs/performance.md); reproduce.py gets work=runs/campaign/NAME
#   (a work folder holds one campaign). NAME's output goes to runs/campaign/NAME.log, its exit
#   status to NAME.rc. A rerun of the same campaign skips its finished cells.
# sync: waits up to WAIT_S seconds (default 0) or until the queue has finished, then copies the
#   campaigns' small result folders (their out=, default experiments/results/reproduction), the
#   logs and the training curves (each cell's metrics.jsonl / evals.jsonl, under training/) to
#   OUT, and prints, per NAME, whether it is queued, running or done (exit status), and its
#   newest training step per cell. ARCHIVE=1: OUT gets one file, campaign.tgz, of the same
#   content, rewritten (atomically) every 30 s of the wait as well, so a call cut short still
#   leaves what had been measured (for a remote machine that returns few, shallow files).
# CAMPAIGN_DIR: where the queue keeps its files and work folders (default runs/campaign).
# stop: SIGTERM to the queue: the training in flight checkpoints and exits (resumable), the
#   rest of the queue does not start.
#
# On a remote machine that copies the working tree afresh at each call, a campaign's out= must
#   lie in an ignored folder (runs/ is ignored: out=runs/results/NAME) or be synced (sync,
#   above) before the next call: the copy removes untracked files that the local tree lacks, so
#   an out= under experiments/results written there is gone at the next call, finished cells
#   and report with it (a rerun collects a cell again only from a work= folder that is still
#   there, else trains it again). Copy the synced folder into experiments/results to commit it.
#
# Example: Table 1's hopper cells, one invocation per method, into one out= (one report of all):
#   for m in expectrl td3 auto; do set -- "$@" "$m" "reproduce.py table=1 envs=hopper methods=$m out=runs/results/hopper progress=false"; done
#   bash experiments/gpu_campaign.sh start "$@"
#   OUT=FOLDER bash experiments/gpu_campaign.sh sync 540   # FOLDER/runs/results/hopper: cells, table, figures
set -u
PY=${PY:-python}
ROOT=$(cd "$(dirname "$0")/.." && pwd)
DIR=${CAMPAIGN_DIR:-$ROOT/runs/campaign}  # the queue's files and work folders
usage="usage: gpu_campaign.sh start NAME 'SCRIPT KEY=VALUE ...' [...] | OUT=FOLDER [ARCHIVE=1] gpu_campaign.sh sync [WAIT_S] | gpu_campaign.sh stop"
[ $# -ge 1 ] || { echo "gpu_campaign.sh: no command given; $usage" >&2; exit 2; }
cmd=$1; shift
mkdir -p "$DIR"

queue_alive() { local p; p=$(cat "$DIR/queue.pid" 2>/dev/null) && kill -0 "$p" 2>/dev/null; }

case "$cmd" in
  start)
    { [ $# -ge 2 ] && [ $(( $# % 2 )) -eq 0 ]; } || { echo "gpu_campaign.sh start: give NAME 'SCRIPT KEY=VALUE ...' pairs; $usage" >&2; exit 2; }
    if queue_alive; then echo "gpu_campaign.sh: a queue is already running (pid $(cat "$DIR/queue.pid")); stop it or wait" >&2; exit 2; fi
    rm -f "$DIR"/*.rc "$DIR"/*.cmd "$DIR"/*.started "$DIR/queue.names"
    names=()
    while [ $# -gt 0 ]; do
      name=$1 line=$2; shift 2
      [[ "$name" =~ ^[A-Za-z0-9_.-]+$ ]] || { echo "gpu_campaign.sh: NAME '$name' must be letters, digits, _ . -" >&2; exit 2; }
      read -r -a words <<< "$line"
      script=${words[0]:-}
      [ -f "$ROOT/experiments/$script" ] || { echo "gpu_campaign.sh: experiments/$script does not exist" >&2; exit 2; }
      work=; [ "$script" != reproduce.py ] || work=" work=$DIR/$name"  # one work folder (lock) each
      echo "$line$work" > "$DIR/$name.cmd"
      names+=("$name")
    done
    printf '%s\n' "${names[@]}" > "$DIR/queue.names"
    # The queue writes its own pid (it leads its new session, so the pid names its process group
    # too): `$!` here would name whatever forked it, which a remote machine ends with the calling
    # shell's session while the queue's session lives on.
    rm -f "$DIR/queue.pid"
    cd "$ROOT" || exit 1
    PYTHONUNBUFFERED=1 setsid bash -c '
      dir=$1 py=$2
      echo $$ > "$dir/queue.pid.part" && mv "$dir/queue.pid.part" "$dir/queue.pid"
      while read -r name; do
        read -r -a words < "$dir/$name.cmd"
        touch "$dir/$name.started"
        "$py" "experiments/${words[0]}" "${words[@]:1}" > "$dir/$name.log" 2>&1 < /dev/null
        echo $? > "$dir/$name.rc"
      done < "$dir/queue.names"' _ "$DIR" "$PY" > "$DIR/queue.log" 2>&1 < /dev/null &
    for _ in $(seq 100); do [ -s "$DIR/queue.pid" ] && break; sleep 0.05; done
    [ -s "$DIR/queue.pid" ] || { echo "gpu_campaign.sh: the queue did not start (see $DIR/queue.log)" >&2; exit 1; }
    for name in "${names[@]}"; do echo "queued $name: $PY experiments/$(cat "$DIR/$name.cmd")"; done
    echo "queue pid $(cat "$DIR/queue.pid")" ;;
  sync)
    [ -n "${OUT:-}" ] || { echo "gpu_campaign.sh sync: OUT is not set; set OUT=FOLDER" >&2; exit 2; }
    wait_s=${1:-0}
    [[ "$wait_s" =~ ^[0-9]+$ ]] || { echo "gpu_campaign.sh sync: WAIT_S='$wait_s' is not a whole number of seconds" >&2; exit 2; }
    archive=${ARCHIVE:-0}
    [[ "$archive" =~ ^[01]$ ]] || { echo "gpu_campaign.sh sync: ARCHIVE='$archive' must be 0 or 1" >&2; exit 2; }
    # copy the results, logs and curves to folder $1
    collect() {
      local dst=$1 name o src m rel
      mkdir -p "$dst/logs"
      while read -r name; do
        cp "$DIR/$name.log" "$dst/logs/" 2>/dev/null
        for m in "$DIR/$name"/*/*/metrics.jsonl "$DIR/$name"/*/*/evals.jsonl; do
          [ -e "$m" ] || continue
          rel=${m#"$DIR/"}; mkdir -p "$dst/training/$(dirname "$rel")"; cp "$m" "$dst/training/$rel"
        done
      done < <(cat "$DIR/queue.names" 2>/dev/null)
      # the campaigns' out= folders (small files), and the default one
      for o in $(grep -ho 'out=[^ ]*' "$DIR"/*.cmd 2>/dev/null | sort -u | sed 's/^out=//') experiments/results/reproduction; do
        src=$o; [ "${o#/}" != "$o" ] || src=$ROOT/$o
        [ -d "$src" ] && mkdir -p "$dst/${o#/}" && cp -r "$src/." "$dst/${o#/}/"
      done
      return 0
    }
    archive_to_out() {
      local stage; stage=$(mktemp -d)
      collect "$stage" && tar czf "$OUT/.campaign.tgz.part" -C "$stage" . && mv "$OUT/.campaign.tgz.part" "$OUT/campaign.tgz"
      rm -rf "$stage"
    }
    mkdir -p "$OUT"
    end=$((SECONDS + wait_s)) next=$SECONDS
    while [ $SECONDS -lt $end ] && queue_alive; do
      if [ "$archive" = 1 ] && [ $SECONDS -ge $next ]; then archive_to_out; next=$((SECONDS + 30)); fi
      sleep 5
    done
    if [ "$archive" = 1 ]; then archive_to_out; else collect "$OUT"; fi
    while read -r name; do
      if [ -e "$DIR/$name.rc" ]; then state="done rc=$(cat "$DIR/$name.rc")"
      elif [ -e "$DIR/$name.started" ] && queue_alive; then state=running
      elif [ -e "$DIR/$name.started" ]; then state="stopped before it finished (start the queue again to resume)"
      elif queue_alive; then state=queued
      else state="not run (queue stopped)"; fi
      echo "== $name: $state"
      for m in "$DIR/$name"/*/*/metrics.jsonl; do
        [ -e "$m" ] || continue
        echo "   ${m#"$DIR/$name/"}: $(tail -n 1 "$m" | grep -o '"step": *[0-9]*' | head -n 1)"
      done
      [ -e "$DIR/$name.log" ] && tail -n 3 "$DIR/$name.log" | sed 's/^/   | /'
    done < <(cat "$DIR/queue.names" 2>/dev/null)
    nvidia-smi --query-gpu=name,utilization.gpu,memory.used --format=csv,noheader 2>/dev/null | sed 's/^/gpu: /' ;;
  stop)
    if queue_alive; then kill -TERM -- "-$(cat "$DIR/queue.pid")" 2>/dev/null && echo "stopped the queue (pid $(cat "$DIR/queue.pid"))"
    else echo "no queue is running"; fi ;;
  *) echo "gpu_campaign.sh: unknown command '$cmd'; $usage" >&2; exit 2 ;;
esac
