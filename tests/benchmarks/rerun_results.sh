#!/usr/bin/env bash
# Rerun every experiment folder of docs/results/ that reports the current defaults, with the
# commands docs/results/README.md lists (seeded: the same code gives the same files, except for
# the wall-time lines; a block rerun with a reading pinned also writes the pinned --sets into
# its header or recorded command line).  The investigation folders made under earlier readings (calibration
# passes 1-4, diagnosis/, ceiling/probes/) are not rerun here; their commands in
# docs/results/README.md name those readings.  The records of sections 11 and 12 made under the
# previous calibration of the motion and the goal area (the reverse at 2 pulses / 10 ms,
# goal_light_max 100; section 13 replaced it) are rerun here with it pinned (PREVIOUS below):
# sensitivity/, room_family/ and ceiling/probes/goal_by_pose.txt.  The records of sections 13-17,
# made under the turning reading that section 18 replaced (turn_rule "either", 8 turns), are
# rerun with it pinned (EITHER8 below): room_family_b1_g150/, time_scale/, route_decided/,
# ceiling/search_default_b1_g150_hold_states.txt, credit_ablation/, still_spells/ and
# turn_rule_place/; the family under today's defaults is room_family_place_12/.
#
#     tests/benchmarks/rerun_results.sh            # everything (about two hours on a 2-core AMD EPYC)
#     tests/benchmarks/rerun_results.sh default    # only the folders whose path contains "default"
set -euo pipefail
cd "$(dirname "$0")/../.."
KR=.venv/bin/khepera-rt
R=docs/results
ROOMS=$R/calibration/rooms
only=${1:-}
# the turning reading of sections 9-17 (section 18 made "place" with 12 turns the default)
EITHER8=(--set reward.turn_rule=either --set reward.turn_run_length=8)
PREVIOUS=(--set actions.backward_speed=2 --set reward.goal_light_max=100 "${EITHER8[@]}")

run() {  # run OUT ARGS...: one experiment into OUT, replacing what was there
    local out=$1
    shift
    if [[ -n $only && $out != *$only* ]]; then return; fi
    rm -rf "$out"
    echo "== $out" >&2
    $KR experiment --quiet --out "$out" "$@"
}

run $R/default
run $R/default_long --steps 20000 --runs 10 --methods profit_sharing,partition
run $R/default_100k --no-plots --steps 100000 --runs 10
run $R/aliased --arena aliased
run $R/open --arena open
run $R/open_long --arena open --steps 20000 --runs 10 --methods random,profit_sharing
for room in wall pillars corner; do
    run $R/rooms/$room --arena $ROOMS/$room.toml
done
run $R/rooms/wall_long --arena $ROOMS/wall.toml --steps 20000 --runs 10 \
    --methods profit_sharing,partition
run $R/sweep_vigilance --sweep learner.vigilance=1,2,3,4,5 --methods profit_sharing,partition
# Sensitivities of the previous default room, under the previous calibration.
for h in 20 35; do
    run $R/sensitivity/obstacle_height_$h --arena $R/sensitivity/default_h$h.toml "${PREVIOUS[@]}"
done
for feature in anyheading nobar noblock; do
    run $R/sensitivity/features/$feature --no-plots \
        --arena $R/sensitivity/features/default_$feature.toml "${PREVIOUS[@]}"
done
for room in $R/sensitivity/block_shift/default_*.toml; do
    name=$(basename "$room" .toml)
    run $R/sensitivity/block_shift/${name#default_} --no-plots --arena "$room" "${PREVIOUS[@]}"
done

# The learner's options and the reward readings, the default first.
sweep() {  # sweep NAME FIELD=V1,V2,...
    run $R/options/$1 --no-plots --sweep "$2" --methods profit_sharing,partition
}
sweep learner_novelty_check learner.novelty_check=false,true
sweep learner_trace learner.trace=replacing,accumulating
sweep learner_trace_loop_free learner.trace=replacing,loop_free
sweep learner_trace_cut learner.trace_cut=goal,reward
sweep learner_decay learner.decay=0.25,0.5,0.9,0.95
sweep learner_decay_on learner.decay_on=every_step,rule_change
sweep learner_child_weights learner.child_weights=parent,w0
sweep reward_obstacle_rule reward.obstacle_rule=onset,tick
sweep reward_turn_rule reward.turn_rule=place,either,same_direction
sweep reward_turn_run_length reward.turn_run_length=12,8
sweep reward_goal_reached_by reward.goal_reached_by=move,any_action
run $R/options/backward_speed_8 --no-plots --set actions.backward_speed=8
run $R/options/turn_speed_16 --no-plots --set actions.turn_speed=16
run $R/options/goal_front_pair_mean --no-plots --set reward.goal_light_combine=mean \
    --set "reward.goal_light_sensors=[2,3]"
run $R/options/open_no_obstacle_penalty --no-plots --arena open --set reward.obstacle_penalty=0
# Random Search under the reward readings (the sweeps above run the learners only)
run $R/options/random_reward_obstacle_rule --no-plots --methods random \
    --sweep reward.obstacle_rule=onset,tick
run $R/options/random_reward_turn_rule --no-plots --methods random \
    --sweep reward.turn_rule=place,either,same_direction
# the defaults before section 18: the turning reading "either" with 8 turns
run $R/options/previous_turn_reading --no-plots "${EITHER8[@]}"
run $R/options/previous_turn_reading_aliased --no-plots --arena aliased "${EITHER8[@]}"

if [[ -z $only || ceiling == *$only* ]]; then
    echo "== $R/ceiling/ceiling.txt" >&2
    (cd tests/benchmarks && ../../.venv/bin/python policy_ceiling.py \
        --arena default,aliased,open,../../$ROOMS/wall.toml,../../$ROOMS/pillars.toml,../../$ROOMS/corner.toml \
        > ../../$R/ceiling/ceiling.txt)
fi

# The family of Fig. 3-like rooms under today's defaults (docs/results/README.md, section 18):
# draws and calibrates its rooms on facts (a) and (b), runs the learners in those that meet
# both, then reruns the same rooms at 20,000 steps (about 15 minutes together).
if [[ -z $only || room_family_place_12 == *$only* ]]; then
    echo "== $R/room_family_place_12" >&2
    rm -rf $R/room_family_place_12
    .venv/bin/python tests/benchmarks/room_family.py --out $R/room_family_place_12 > /dev/null
    .venv/bin/python tests/benchmarks/room_family.py --from $R/room_family_place_12 \
        --steps 20000 --runs 10 --out $R/room_family_place_12/steps_20000 > /dev/null
fi
# Section 13's family, under the turning reading of sections 9-17 (EITHER8): the same, and
# diagnoses every room.
if [[ -z $only || room_family_b1_g150 == *$only* ]]; then
    echo "== $R/room_family_b1_g150" >&2
    rm -rf $R/room_family_b1_g150
    .venv/bin/python tests/benchmarks/room_family.py --out $R/room_family_b1_g150 \
        "${EITHER8[@]}" > /dev/null
    .venv/bin/python tests/benchmarks/room_family.py --from $R/room_family_b1_g150 \
        --steps 20000 --runs 10 --out $R/room_family_b1_g150/steps_20000 "${EITHER8[@]}" \
        > /dev/null
    for n in 001 012; do
        run $R/room_family_b1_g150/random_contact/family-$n --no-plots --methods random \
            --runs 10 --steps 20000 --arena $R/room_family_b1_g150/rooms/family-$n.toml \
            "${EITHER8[@]}"
    done
    mkdir -p $R/room_family_b1_g150/diagnosis
    for room in $R/room_family_b1_g150/rooms/family-*.toml; do  # about 22 minutes
        n=$(basename "$room" .toml)
        (cd tests/benchmarks && ../../.venv/bin/python diagnose_policy.py --runs 10 \
            --steps 20000 --arena "../../$room" --method profit_sharing "${EITHER8[@]}" \
            > ../../$R/room_family_b1_g150/diagnosis/${n}_profit_sharing_20k.txt)
    done
fi

# PS's time scale split in two over both families (section 13.3; about 3 minutes).
if [[ -z $only || time_scale == *$only* ]]; then
    echo "== $R/time_scale" >&2
    mkdir -p $R/time_scale
    TS=tests/benchmarks/time_scale.py
    .venv/bin/python $TS --rooms $R/room_family_b1_g150/rooms "${EITHER8[@]}" \
        > $R/time_scale/room_family_b1_g150.txt
    .venv/bin/python $TS --rooms $R/room_family_b1_g150/rooms --method random "${EITHER8[@]}" \
        > $R/time_scale/room_family_b1_g150_random.txt
    .venv/bin/python $TS --rooms $R/room_family/rooms "${PREVIOUS[@]}" \
        > $R/time_scale/room_family_previous.txt
fi

# Section 12's family, under the previous calibration, and its Random-only calibrations.
if [[ -z $only || room_family == *$only* ]]; then
    echo "== $R/room_family" >&2
    rm -rf $R/room_family
    .venv/bin/python tests/benchmarks/room_family.py --out $R/room_family "${PREVIOUS[@]}" \
        > /dev/null
    .venv/bin/python tests/benchmarks/room_family.py --from $R/room_family --steps 20000 \
        --runs 10 --out $R/room_family/steps_20000 "${PREVIOUS[@]}" > /dev/null
    for g in 125 150 200 250; do
        .venv/bin/python tests/benchmarks/room_family.py --random-only \
            --set actions.backward_speed=2 --set reward.goal_light_max=$g "${EITHER8[@]}" \
            --out $R/room_family/calibration_goal_light/g$g > /dev/null
    done
    for v in 1:100 3:100 1:150; do
        .venv/bin/python tests/benchmarks/room_family.py --random-only \
            --set actions.backward_speed=${v%%:*} --set reward.goal_light_max=${v##*:} \
            "${EITHER8[@]}" \
            --out $R/room_family/calibration_motion/b${v%%:*}_g${v##*:} > /dev/null
    done
    mkdir -p $R/room_family/diagnosis
    for n in 001 009 012 018; do
        (cd tests/benchmarks && ../../.venv/bin/python diagnose_policy.py --runs 10 \
            --steps 20000 --arena ../../$R/room_family/rooms/family-$n.toml \
            --method profit_sharing "${PREVIOUS[@]}" \
            > ../../$R/room_family/diagnosis/family-${n}_profit_sharing_20k.txt)
    done
    # random_vs_ps.txt is section 12's record and is not rerun: it pools the results.json
    # folders as they were then, and rerun now it would pool two calibrations.
fi
if [[ -z $only || goal_by_pose == *$only* ]]; then
    echo "== $R/ceiling/probes/goal_by_pose.txt" >&2
    for a in $R/calibration/pass7-default/default_before.toml open $ROOMS/wall.toml \
        $R/room_family/rooms/*.toml; do
        for g in light pose; do
            .venv/bin/python $R/ceiling/probes/goal_by_pose.py --goal $g --arena $a \
                "${PREVIOUS[@]}"
        done
    done > $R/ceiling/probes/goal_by_pose.txt 2>&1
fi
if [[ -z $only || route_decided == *$only* ]]; then
    # section 14: when PS decides the searched route's states (the route is that of
    # ceiling/search_default_b1_g150.txt's policy; the search itself is not rerun here)
    echo "== $R/route_decided" >&2
    ROUTE=0:forward,81:forward,1:forward,82:turn_right,84:turn_right
    RD="../../.venv/bin/python route_decided.py ${EITHER8[*]} --route $ROUTE"
    (cd tests/benchmarks && O=../../$R/route_decided &&
        $RD > $O/default.txt &&
        $RD --threshold 0.3 > $O/default_threshold_0.3.txt &&
        ../../.venv/bin/python route_decided.py "${EITHER8[@]}" --route 0:forward,81:forward \
            > $O/default_0_81.txt &&
        $RD --set learner.decay_on=rule_change > $O/decay_on_rule_change.txt &&
        $RD --set learner.trace=loop_free > $O/trace_loop_free.txt &&
        $RD --set learner.decay=0.95 > $O/decay_0.95.txt &&
        $RD --set learner.decay=0.965 > $O/decay_0.965.txt &&
        $RD --steps 100000 > $O/default_100k.txt)
    rm -rf $R/route_decided/decay_5000
    $KR experiment --quiet --no-plots --sweep learner.decay=0.9,0.95,0.965 "${EITHER8[@]}" \
        --methods profit_sharing,partition --out $R/route_decided/decay_5000 > /dev/null
fi
if [[ -z $only || hold_states == *$only* || ceiling == *$only* ]]; then
    # section 14: PS started from the searched policy in some of its route's states
    H=$R/ceiling/search_default_b1_g150_hold_states.txt
    echo "== $H" >&2
    {
        echo "# PS started from the searched policy (search_default_b1_g150_mu.npy, today's" \
            "default room and calibration) in some base states only, w0 elsewhere; default" \
            "room, 20 runs x 5000 steps, seed 0"
        echo "# cd tests/benchmarks && ../../.venv/bin/python policy_search.py --load" \
            "../../docs/results/ceiling/search_default_b1_g150_mu.npy --hold-states STATES"
        for s in 0 81 0,81 1,82,84 0,81,1,82,84; do
            (cd tests/benchmarks && ../../.venv/bin/python policy_search.py "${EITHER8[@]}" \
                --load ../../docs/results/ceiling/search_default_b1_g150_mu.npy \
                --hold-states $s | grep 'only (w0')
        done
        # section 15: state 81 held at the same strength for another action
        for a in turn_right turn_left backward; do
            (cd tests/benchmarks && ../../.venv/bin/python policy_search.py "${EITHER8[@]}" \
                --load ../../docs/results/ceiling/search_default_b1_g150_mu.npy \
                --hold-states 0,81 --hold-as 81:$a | grep 'only (w0')
        done
    } > $H
fi
if [[ -z $only || exit_81 == *$only* ]]; then
    # section 15: the rule that left state 81 before each goal, PS and Random, in the default
    # room and the 16 family rooms (today's defaults, in the rooms rescaled for them:
    # room_family_b1_g150/rooms; section 15 first ran section 12's rooms, rescaled for the
    # previous calibration, by mistake: section 16 corrects it), and a table of them; then
    # states 0 and 81 held (forward or a right turn in 81) in three family rooms
    E=$R/route_decided/exit_81
    echo "== $E" >&2
    (cd tests/benchmarks && O=../../$E &&
        for f in ../../$R/room_family_b1_g150/rooms/family-*.toml default; do
            n=$(basename $f .toml)
            for m in profit_sharing random; do
                ../../.venv/bin/python route_decided.py "${EITHER8[@]}" --arena $f --route 0:forward,81:forward \
                    --method $m > $O/${n}_$m.txt
            done
        done &&
        ../../.venv/bin/python route_decided.py "${EITHER8[@]}" --route 0:forward,81:forward \
            --method partition > $O/default_partition.txt &&
        for n in 1000 5000; do
            ../../.venv/bin/python route_decided.py "${EITHER8[@]}" --route 0:forward,81:forward --steps $n \
                > $O/default_profit_sharing_$n.txt
        done &&
        ../../.venv/bin/python exit_81_table.py $O/*_profit_sharing.txt $O/*_random.txt > $O/table.md &&
        {
            echo "# PS started from the searched policy of the default room" \
                "(ceiling/search_default_b1_g150_mu.npy) in states 0 and 81 only (w0" \
                "elsewhere), state 81 as searched (forward) or with its top action exchanged" \
                "for a right turn, in three family rooms (today's defaults), 20 runs x 5000" \
                "steps, seed 0"
            echo "# tests/benchmarks/rerun_results.sh exit_81 (policy_search.py --arena ROOM" \
                "--load MU --hold-states 0,81 --hold-as 81:ACTION)"
            for room in family-006 family-001 family-000; do
                for a in forward turn_right; do
                    ../../.venv/bin/python policy_search.py "${EITHER8[@]}" \
                        --arena ../../$R/room_family_b1_g150/rooms/$room.toml \
                        --load ../../$R/ceiling/search_default_b1_g150_mu.npy \
                        --hold-states 0,81 --hold-as 81:$a | grep 'only (w0' | sed "s/^/$room: /"
                done
            done
        } > $O/hold_as_family.txt &&
        # family-006 again with 40 runs: its two intervals overlap at 20
        {
            echo "# family-006 as in hold_as_family.txt, 40 runs x 5000 steps, seed 0 (the" \
                "first 20 runs are those of hold_as_family.txt)"
            for a in forward turn_right; do
                ../../.venv/bin/python policy_search.py "${EITHER8[@]}" --runs 40 \
                    --arena ../../$R/room_family_b1_g150/rooms/family-006.toml \
                    --load ../../$R/ceiling/search_default_b1_g150_mu.npy \
                    --hold-states 0,81 --hold-as 81:$a | grep 'only (w0' | sed "s/^/family-006: /"
            done
        } > $O/hold_as_family-006_40_runs.txt)
fi
if [[ -z $only || credit_ablation == *$only* ]]; then
    # section 16: PS with some states deaf to one kind of credit (the penalties', the goals'
    # or both), each condition against the first on the same seeds; about 30 minutes
    C=$R/credit_ablation
    echo "== $C" >&2
    mkdir -p $C
    (cd tests/benchmarks && CA="../../.venv/bin/python credit_ablation.py ${EITHER8[*]}" &&
        $CA --runs 40 --condition none --condition 81:both --condition 81:goals \
            --condition 81:penalties --condition '~81:penalties' --condition all:penalties \
            --condition all:goals > ../../$C/default.txt &&
        for n in 000 006; do
            $CA --arena ../../$R/room_family_b1_g150/rooms/family-$n.toml --condition none \
                --condition 81:both --condition 81:goals --condition 81:penalties \
                > ../../$C/family-$n.txt
        done &&
        $CA --runs 40 --method partition --condition none --condition 81:both \
            --condition 81:goals > ../../$C/default_partition.txt &&
        $CA --runs 40 --method partition --condition none --condition 81:both \
            --condition 81/base:both --condition 81/parted:both > ../../$C/partition_split.txt &&
        $CA --runs 40 --method partition --condition none --condition 81:both \
            --set learner.child_weights=w0 > ../../$C/partition_child_weights_w0.txt &&
        $CA --runs 80 --condition none --condition 81:both > ../../$C/default_81_80_runs.txt &&
        # where PS's learning is: only some states learn, against none learning (all:both)
        $CA --runs 40 --condition all:both --condition none --condition '~0:both' \
            --condition '~0-80:both' --condition 0:both --condition 0-80:both \
            > ../../$C/localize_default.txt &&
        for n in 000 006 020; do
            $CA --arena ../../$R/room_family_b1_g150/rooms/family-$n.toml --condition all:both \
                --condition none --condition '~0:both' --condition '~0-80:both' \
                > ../../$C/localize_family-$n.txt
        done &&
        # the goals' credit to the lamp-not-ahead states undone, under four trace readings
        for s in default learner.trace=loop_free learner.decay_on=rule_change \
            learner.decay=0.965; do
            n=${s#learner.}
            $CA --runs 40 --condition none --condition 81-161:goals \
                $([[ $s == default ]] || echo --set $s) > ../../$C/dark_goals_${n/=/_}.txt
        done)
fi
if [[ -z $only || credit_ablation_2 == *$only* ]]; then
    # section 17: PS against state 0 learning alone, paired; partition's cost in base state 81
    # with parted states started at w0; partition with 81 at w0 in three family rooms; state 0
    # with other states learning; state 81 at w0 over 160 PS runs (about 20 minutes)
    C=$R/credit_ablation
    F=../../$R/room_family_b1_g150/rooms
    echo "== $C (section 17)" >&2
    mkdir -p $C
    (cd tests/benchmarks && CA="../../.venv/bin/python credit_ablation.py ${EITHER8[*]}" &&
        $CA --runs 40 --condition '~0:both' --condition none --condition '~0-80:both' \
            > ../../$C/ps_vs_state_0_default.txt &&
        for n in 000 006 020; do
            $CA --runs 40 --arena $F/family-$n.toml --condition '~0:both' --condition none \
                --condition '~0-80:both' > ../../$C/ps_vs_state_0_family-$n.txt
        done &&
        $CA --runs 40 --arena $F/family-020.toml --condition '~0-80:both' --condition none \
            --condition '0-80:both' --condition all:both \
            > ../../$C/ps_vs_lamp_ahead_family-020.txt &&
        for n in default family-020; do
            $CA --runs 40 $([[ $n == default ]] || echo --arena $F/$n.toml) \
                --condition '~0:both' --condition '~0,81-161:both' --condition none \
                > ../../$C/state_0_with_lamp_not_ahead_$n.txt
        done &&
        $CA --runs 40 --condition '~0:both' --condition '~0,81-161:both' \
            --condition '~0,82-161:both' --condition '~0,81:both' \
            > ../../$C/state_0_with_81_or_the_rest_default.txt &&
        $CA --runs 40 --condition '~0:both' --condition '~0,81:both' \
            --condition '~0,81:both+81:goals' --condition '~0,81:both+81:penalties' \
            > ../../$C/state_0_with_81_by_credit_default.txt &&
        $CA --runs 40 --condition '~0-80:both' --condition '~0-81:both' --condition '~0,81:both' \
            > ../../$C/lamp_ahead_with_81_default.txt &&
        # state 81 at w0 in PS over 160 runs (they include the 40 and the 80 of section 16)
        $CA --runs 160 --condition none --condition 81:both > ../../$C/default_81_160_runs.txt &&
        $CA --runs 160 --condition none --condition 81:goals --condition 81:penalties \
            > ../../$C/default_81_by_credit_160_runs.txt &&
        $CA --runs 40 --method partition --set learner.child_weights=w0 --condition none \
            --condition 81/base:both --condition 81/parted:both \
            > ../../$C/partition_split_child_weights_w0.txt &&
        for n in 000 006 020; do
            $CA --runs 40 --method partition --arena $F/family-$n.toml --condition none \
                --condition 81:both --condition 81/base:both > ../../$C/partition_family-$n.txt
        done)
fi
if [[ -z $only || route_light == *$only* ]]; then
    # section 17: the share of the shortest route taken with the lamp ahead (about 5 minutes)
    O=$R/route_light
    echo "== $O" >&2
    mkdir -p $O
    (cd tests/benchmarks && ../../.venv/bin/python route_light.py --arena default \
        --arena aliased --family ../../$R/room_family_b1_g150 > ../../$O/route_light.txt)
fi
if [[ -z $only || still_spells == *$only* || turn_rule_place == *$only* ]]; then
    # section 17.5-17.6: turning at the same place and the turning penalty; the "place"
    # reading, its run length calibrated on Random, and PS under it (about 12 minutes)
    O=$R/still_spells
    echo "== $O" >&2
    mkdir -p $O
    (cd tests/benchmarks && SS="../../.venv/bin/python still_spells.py ${EITHER8[*]}" &&
        $SS --runs 40 --condition none --condition 81:both --condition 81:goals \
            --condition all:both > ../../$O/default.txt &&
        $SS --runs 40 --condition none --condition 81:both --condition all:both \
            --set reward.turn_rule=place > ../../$O/default_place.txt)  # 8 turns (EITHER8)
    rm -rf $R/turn_rule_place/default $R/turn_rule_place/family_random
    $KR experiment --quiet --no-plots --sweep reward.turn_rule=either,place \
        --set reward.turn_run_length=8 --out $R/turn_rule_place/default
    .venv/bin/python tests/benchmarks/room_family.py --from $R/room_family_b1_g150 \
        --random-only --set reward.turn_rule=place --set reward.turn_run_length=8 \
        --out $R/turn_rule_place/family_random \
        > /dev/null
    # section 17.6: the run length under "place", calibrated on Random alone over the family
    for n in 9 10 11 12 16 20 24 32; do
        rm -rf $R/turn_rule_place/family_random_run_$n
        .venv/bin/python tests/benchmarks/room_family.py --from $R/room_family_b1_g150 \
            --random-only --set reward.turn_rule=place --set reward.turn_run_length=$n \
            --out $R/turn_rule_place/family_random_run_$n > /dev/null
    done
    # then PS and partition under it, as predictions
    P="--set reward.turn_rule=place --set reward.turn_run_length=12"
    rm -rf $R/turn_rule_place/default_run_12 $R/turn_rule_place/family_run_12
    $KR experiment --quiet --no-plots $P --out $R/turn_rule_place/default_run_12
    .venv/bin/python tests/benchmarks/room_family.py --from $R/room_family_b1_g150 $P \
        --out $R/turn_rule_place/family_run_12 > /dev/null
    (cd tests/benchmarks && PR="../../.venv/bin/python paired_readings.py" &&
        L12="reward.turn_rule=place;reward.turn_run_length=12" &&
        E8="reward.turn_rule=either;reward.turn_run_length=8" &&
        $PR --runs 40 --config "$E8" --config "reward.turn_rule=place;reward.turn_run_length=8" \
            --config "$L12" > ../../$R/turn_rule_place/paired_default_profit_sharing.txt &&
        $PR --runs 40 --method partition --config "$E8" --config "$L12" \
            > ../../$R/turn_rule_place/paired_default_partition.txt &&
        $PR --runs 160 --config "$E8" --config "$L12" \
            > ../../$R/turn_rule_place/paired_default_profit_sharing_160_runs.txt &&
        ../../.venv/bin/python still_spells.py --runs 40 --condition none --condition 81:both \
            --condition all:both --set reward.turn_rule=place --set reward.turn_run_length=12 \
            > ../../$R/still_spells/default_place_run_12.txt)
fi
if [[ -z $only || section_18 == *$only* ]]; then  # (not "place_12": the family block matches it)
    # section 18, under today's defaults ("place", 12 turns): state 81 at w0 over 160 PS runs,
    # as section 17.4 did under "either" with 8 turns, and PS's time scale over the family
    # drawn under them, then rooms/wall and state 81 again (about 12 minutes)
    echo "== $R/credit_ablation/place_12_default_81_160_runs.txt" >&2
    (cd tests/benchmarks && ../../.venv/bin/python credit_ablation.py --runs 160 \
        --condition none --condition 81:both \
        > ../../$R/credit_ablation/place_12_default_81_160_runs.txt &&
        ../../.venv/bin/python credit_ablation.py --runs 160 --condition none \
            --condition 81:goals --condition 81:penalties \
            > ../../$R/credit_ablation/place_12_default_81_by_credit_160_runs.txt &&
        # 17.6's paired comparison of the two readings again, on seeds never run before
        ../../.venv/bin/python paired_readings.py --runs 160 --seed 1 \
            --config "reward.turn_rule=either;reward.turn_run_length=8" --config default \
            > ../../$R/turn_rule_place/paired_default_profit_sharing_160_runs_seed_1.txt &&
        # section 15's reading of state 81 (the rule that left it before each goal), today
        ../../.venv/bin/python route_decided.py --route 0:forward,81:forward \
            > ../../$R/route_decided/place_12_default_0_81.txt &&
        ../../.venv/bin/python route_decided.py --route 0:forward,81:forward --steps 5000 \
            > ../../$R/route_decided/place_12_default_0_81_5000.txt)
    .venv/bin/python tests/benchmarks/time_scale.py --rooms $R/room_family_place_12/rooms \
        > $R/time_scale/room_family_place_12.txt
    # rooms/wall, where PS got fewer goals under today's reading: paired with the previous
    # reading (40 runs, then 160 that include them), and the turning spells under each
    O=$R/turn_rule_place/wall
    mkdir -p $O
    (cd tests/benchmarks && W=../../$R/calibration/rooms/wall.toml &&
        PR="../../.venv/bin/python paired_readings.py --arena $W" &&
        E8="reward.turn_rule=either;reward.turn_run_length=8" &&
        $PR --runs 40 --config "$E8" --config default > ../../$O/paired_profit_sharing.txt &&
        $PR --runs 160 --config "$E8" --config default \
            > ../../$O/paired_profit_sharing_160_runs.txt &&
        $PR --runs 160 --seed 1 --config "$E8" --config default \
            > ../../$O/paired_profit_sharing_160_runs_seed_1.txt &&
        SS="../../.venv/bin/python still_spells.py --arena $W --runs 40 --condition none" &&
        $SS "${EITHER8[@]}" > ../../$O/still_spells_either_8.txt &&
        $SS > ../../$O/still_spells_place_12.txt)
fi

if [[ -z $only || section_19 == *$only* ]]; then
    # section 19, under today's defaults: whether a run's first lesson in state 81 sets what the
    # goals' credit there costs (160 runs, seed 0 and fresh seed 2), each kind of lesson undone
    # by intervention (--by-exit: fresh seeds 3 and 4 in the default room, seed 3 in three
    # family rooms; with partition, seed 5), and what PS learns in family-020 beyond state 0,
    # state by state (80 runs, seeds 0 and 1; about an hour in all)
    echo "== $R/first_lesson/" >&2
    mkdir -p $R/first_lesson
    (cd tests/benchmarks && FL="../../.venv/bin/python first_lesson.py --runs 160" &&
        $FL > ../../$R/first_lesson/default_81_goals_160_runs.txt &&
        $FL --seed 2 > ../../$R/first_lesson/default_81_goals_160_runs_seed_2.txt &&
        $FL --seed 3 --by-exit > ../../$R/first_lesson/by_exit_default_seed_3.txt &&
        $FL --seed 4 --by-exit > ../../$R/first_lesson/by_exit_default_seed_4.txt &&
        # 19.4: with the State Partition Method, and PS on the same seeds
        $FL --seed 5 --by-exit --method partition \
            > ../../$R/first_lesson/by_exit_default_partition_seed_5.txt &&
        $FL --seed 5 --by-exit > ../../$R/first_lesson/by_exit_default_seed_5.txt &&
        for N in 000 006 020; do
            $FL --seed 3 --by-exit --arena ../../$R/room_family_place_12/rooms/family-$N.toml \
                > ../../$R/first_lesson/by_exit_family-${N}_seed_3.txt || exit 1
        done)
    (cd tests/benchmarks && F=../../$R/room_family_place_12/rooms/family-020.toml &&
        # the states the conditions below add to state 0: the busiest under PS there
        ../../.venv/bin/python credit_ablation.py --arena $F --runs 20 --condition none \
            --top-states 12 > ../../$R/credit_ablation/place_12_family-020_top_states.txt &&
        for seed in 0 1; do
            out=../../$R/credit_ablation/place_12_localize_family-020.txt
            [[ $seed == 0 ]] || out=${out%.txt}_seed_$seed.txt
            ../../.venv/bin/python credit_ablation.py --arena $F --runs 80 --seed $seed \
                --condition "~0:both" --condition none --condition "~0,81:both" \
                --condition "~0,9:both" --condition "~0,99:both" --condition "~0,88:both" \
                --condition "~0,96:both" --condition "~0,18:both" --condition "~0-80:both" \
                > $out || exit 1
        done)
fi

if [[ -z $only || section_20 == *$only* ]]; then
    # section 20, under today's defaults: where state 81's lessons are taken and the history
    # behind them (history_81.py: PS and partition on seeds 5 and 6 in the default room, seed
    # 3 in family-006 and family-020), and where a state's rules lead from each of its stays
    # under Random Search, in every shipped room and the family (state_aliasing.py); and
    # section 19.2's reading by intervention in the other 13 family rooms (first_lesson.py
    # --by-exit, seed 3; about two hours in all)
    echo "== $R/history_81/, $R/state_aliasing/, $R/first_lesson/ (13 family rooms)" >&2
    mkdir -p $R/history_81 $R/state_aliasing
    (cd tests/benchmarks && H="../../.venv/bin/python history_81.py --runs 160" &&
        F=../../$R/room_family_place_12/rooms &&
        for method in profit_sharing partition; do
            for seed in 5 6; do
                $H --seed $seed --method $method \
                    > ../../$R/history_81/default_${method}_seed_$seed.txt || exit 1
            done
            for N in 006 020; do
                $H --seed 3 --method $method --arena $F/family-$N.toml \
                    > ../../$R/history_81/family-${N}_${method}_seed_3.txt || exit 1
            done
        done
        for room in default aliased open $F/family-*.toml; do
            ../../.venv/bin/python state_aliasing.py --arena $room \
                > ../../$R/state_aliasing/$(basename $room .toml).txt || exit 1
        done
        for N in 001 003 004 008 009 010 012 015 016 017 018 019 021; do
            ../../.venv/bin/python first_lesson.py --runs 160 --seed 3 --by-exit \
                --arena $F/family-$N.toml > ../../$R/first_lesson/by_exit_family-${N}_seed_3.txt \
                || exit 1
        done
        ../../.venv/bin/python by_exit_table.py ../../$R/first_lesson/by_exit_family-*_seed_3.txt \
            --route-light ../../$R/route_light/route_light.txt \
            > ../../$R/first_lesson/by_exit_family_table.txt)
fi
