# Sourced by the multi-seed learning scripts (bench-seeds.sh, seeds-at-steps.sh).
#
# for_each_run OUT FUNC: for each seed of $SEEDS (0 1 2) and each variant of $VARIANTS (a
# space-separated list of NAME or NAME:FLAGS, NAME without dashes, FLAGS comma-separated;
# default "defaults", no flags), seed by seed and every variant in turn, prints the run's line and
# calls FUNC RUN_NAME SEED FLAGS..., RUN_NAME being <basename of OUT>-<NAME>-seed<SEED>.
for_each_run() {
    local out="$1" func="$2" seed variant vname name
    for seed in ${SEEDS:-0 1 2}; do
        for variant in ${VARIANTS:-defaults}; do
            vname="${variant%%:*}"
            local flags=()
            if [[ "$variant" == *:* ]]; then
                IFS=',' read -r -a flags <<< "${variant#*:}"
            fi
            name="$(basename "$out")-$vname-seed$seed"
            echo "== $vname seed $seed: $name (${flags[*]:-no flags})"
            "$func" "$name" "$seed" "${flags[@]}"
        done
    done
}
