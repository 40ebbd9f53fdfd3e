# Shared by the device_*.sh scripts (sourced; they set LOG and TA first).
# data ENV KIND: build (or find cached) a dataset on the CPU, the same bits as the other
# cells' data; its JSON line (path, content checksum, wall time) goes to $LOG/data_ENV_KIND.log
data() { JAX_PLATFORMS=cpu python3 -m mboil_jax.data make --env "$1" --kind "$2" >> "$LOG/data_$1_$2.log" 2>&1; }
# xa SCRIPT ARGS...: one experiment script with the shared train flags, then its exit status
xa() { python3 "experiments/$1.py" --train-args "$TA" "${@:2}"; echo "$* : exit $?"; }
