#!/usr/bin/env bash
# One training across a Slurm allocation: router and learner on the first node, actors on the
# others (ACTORS_PER_NODE each; on a one-node allocation they share the first node), TLS with
# mutual authentication and the router's access control.
#   sbatch --nodes=5 deploy/slurm/valex.sbatch configs/hopper-m1.toml [LEARNER FLAGS...]
#   sbatch --wait --nodes=1 deploy/slurm/valex.sbatch deploy/slurm/hopper-smoke.toml   # a short run
# Run from a checkout on a shared file system (built: scripts/setup.sh). Certificates are made
# per job under runs/<run>/certs; the CA key is deleted at once. Actor ids are <node>-<i>.
# RUN (default valex-<job id>) names the run; VALEX_PORT (default 7447) is the router's port.
#SBATCH --job-name=valex
#SBATCH --nodes=3
#SBATCH --ntasks-per-node=1
#SBATCH --exclusive
set -euo pipefail
config=${1:?usage: sbatch deploy/slurm/valex.sbatch CONFIG.toml [LEARNER FLAGS...]}
shift
per_node=${ACTORS_PER_NODE:-2}
port=${VALEX_PORT:-7447}
run=${RUN:-valex-$SLURM_JOB_ID}
cd "${SLURM_SUBMIT_DIR:-.}"
mapfile -t nodes < <(scontrol show hostnames "$SLURM_JOB_NODELIST")
head=${nodes[0]}
actor_nodes=("${nodes[@]:1}")
[ ${#actor_nodes[@]} -gt 0 ] || actor_nodes=("$head")
actors=()
for node in "${actor_nodes[@]}"; do
  for i in $(seq 0 $((per_node - 1))); do actors+=("$node-$i"); done
done

certs=runs/$run/certs
bash deploy/certs/make-certs.sh "$certs" "router=$head" learner=learner $(printf 'actor=%s ' "${actors[@]}") >/dev/null
python3 deploy/zenoh/make-config.py router --certs "$certs" --name "$head" --run "$run" --actors "${actors[@]}" \
  --learner learner -o "$certs/router.json5"
for name in learner "${actors[@]}"; do
  python3 deploy/zenoh/make-config.py client --certs "$certs" --name "$name" -o "$certs/$name.json5"
done
rm -f "$certs/ca.key"
endpoint=tls/$head:$port

srun --nodes=1 --ntasks=1 -w "$head" --overlap target/release/valex-learner router \
  --zenoh-config "$certs/router.json5" --listen "tls/0.0.0.0:$port" &
router=$!
# The learner, a zenoh client, gives up at once if no router answers; actors retry.
timeout 60 bash -c "until (exec 3<>/dev/tcp/$head/$port) 2>/dev/null; do sleep 0.5; done"
env_id=$(python3 -c 'import sys, tomllib; print(tomllib.load(open(sys.argv[1], "rb"))["env"]["id"])' "$config")
for k in "${!actor_nodes[@]}"; do
  node=${actor_nodes[$k]}
  # Actor <node>-<i>, seeded 10000 * (its index + 1): distinct, and the same for the same allocation shape.
  srun --nodes=1 --ntasks=1 -w "$node" --overlap bash -c '
    for i in $(seq 0 $(($2 - 1))); do
      id=$1-$i
      .venv/bin/valex-actor --env "$3" --run "$4" --actor-id "$id" --seed $((10000 * ($5 * $2 + i + 1))) \
        --connect "$6" --zenoh-config "$7/$id.json5" --quiet &
    done
    wait' _ "$node" "$per_node" "$env_id" "$run" "$k" "$endpoint" "$certs" &
done
status=0
srun --nodes=1 --ntasks=1 -w "$head" --overlap target/release/valex-learner train --config "$config" --name "$run" \
  --set "rollout.actors=${#actors[@]}" --zenoh-mode client --connect "$endpoint" --zenoh-config "$certs/learner.json5" \
  "$@" || status=$?
# The router is this job's first step (.0): SIGTERM to its task closes it cleanly (a signal to its
# srun would have Slurm SIGKILL the step after KillWait instead).
scancel --signal=TERM "$SLURM_JOB_ID.0" 2>/dev/null || kill "$router" 2>/dev/null || true
wait || true
exit $status
