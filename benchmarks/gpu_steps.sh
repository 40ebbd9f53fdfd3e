# Shared by the GPU benchmark sets (gpu_bench.sh, gpu_followup.sh); source it after
# setting budget (seconds for the whole run) and LOG (the folder packed into
# PACK_DIR/bench.tgz; PACK_DIR defaults to LOG).
# step NAME SECONDS CMD... runs CMD under min(SECONDS, what is left) into $LOG/NAME.log and
# re-packs the archive after each step, so a run stopped at its limit still leaves what finished.
start=$(date +%s)
left() { echo $(( budget - ($(date +%s) - start) )); }
pack() { (cd "$LOG" && tar czf "${PACK_DIR:-$LOG}/.bench.tmp" --exclude=./trace --exclude=./hlo --exclude='*.tmp' --exclude=./bench.tgz . && mv -f "${PACK_DIR:-$LOG}/.bench.tmp" "${PACK_DIR:-$LOG}/bench.tgz"); }
step() {
  local name=$1 lim=$2; shift 2
  local l; l=$(left); [ "$l" -lt "$lim" ] && lim=$l
  [ "$lim" -le 5 ] && { echo "$name: no time left" >> "$LOG/steps.log"; return; }
  local t0; t0=$(date +%s)
  timeout "$lim" "$@" > "$LOG/$name.log" 2>&1
  echo "$name: exit $? after $(( $(date +%s) - t0 )) s (limit $lim)" >> "$LOG/steps.log"
  pack
}
