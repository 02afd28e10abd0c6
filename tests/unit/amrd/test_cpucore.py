"""What the robot computer gives the loop's CPU (amrd.runtime.cpucore): the kernel's files read from a fake
tree, what a shared core lacks named with its fix, the record realtime.apply reports and the bench's line."""
import pytest

from amrd.runtime import cpucore, realtime
from amrd.runtime.cpucore import describe, lacks, parse_cpulist, read_facts, report


def write(root, rel, text):
    p = root / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)


def make_tree(root, isolated="3\n", nohz_full="3\n", rt="1\n", governor="performance\n", states=(
        ("POLL", 0, 0), ("C1", 1, 0), ("C6", 133, 1)), irqs=(("3", "0-3"), ("0-2", "0-2"), ("3", "3"))):
    """A robot computer's /sys and /proc for CPU 3: idle states (name, latency, disabled), IRQs (effective,
    allowed)."""
    cpu = "sys/devices/system/cpu"
    write(root, f"{cpu}/isolated", isolated)
    write(root, f"{cpu}/nohz_full", nohz_full)
    write(root, "sys/kernel/realtime", rt)
    write(root, f"{cpu}/cpuidle/current_driver", "intel_idle\n")
    for k, (name, lat, off) in enumerate(states):
        for f, v in (("name", name), ("latency", lat), ("disable", off)):
            write(root, f"{cpu}/cpu3/cpuidle/state{k}/{f}", f"{v}\n")
    write(root, f"{cpu}/cpu3/cpufreq/scaling_governor", governor)
    for n, (eff, allowed) in enumerate(irqs, start=20):
        write(root, f"proc/irq/{n}/effective_affinity_list", eff + "\n")
        write(root, f"proc/irq/{n}/smp_affinity_list", allowed + "\n")
    return str(root)


def test_cpulists_parse_ranges_singles_and_empty_and_name_a_malformed_text():
    assert parse_cpulist("0-2,5") == {0, 1, 2, 5}
    assert parse_cpulist("3") == {3} and parse_cpulist("3\n") == {3}
    assert parse_cpulist("") == frozenset() and parse_cpulist("\n") == frozenset()
    for bad in ("0-", "a", "3-1", "1,,2"):
        with pytest.raises(ValueError, match=f"cpulist {bad!r}"):
            parse_cpulist(bad)


def test_the_facts_of_an_isolated_rt_core_are_read_from_its_files(tmp_path):
    facts = read_facts([3], make_tree(tmp_path), uname_version="#1 SMP PREEMPT_DYNAMIC")
    assert facts["isolated"] == [3] and facts["nohz_full"] == [3]
    assert facts["preempt"] == "PREEMPT_RT"  # sys/kernel/realtime wins over the uname string
    assert facts["idle_driver"] == "intel_idle"
    (cpu3,) = facts["per_cpu"]
    assert [s["name"] for s in cpu3["idle_states"]] == ["POLL", "C1", "C6"]
    assert cpu3["idle_states"][2] == {"name": "C6", "latency_us": 133, "disabled": True}
    assert cpu3["idle_deepest_us"] == 1  # C6 disabled: C1 is the deepest enabled
    assert cpu3["governor"] == "performance"
    assert cpu3["irqs"] == 2 and facts["irqs"] == 2  # IRQs 20 and 22 may run on CPU 3, 21 may not
    assert facts["irqs_movable"] == 1  # only IRQ 20 is allowed elsewhere too (22 is pinned to CPU 3)


def test_an_empty_tree_leaves_every_fact_unknown_without_raising(tmp_path):
    facts = read_facts([0], str(tmp_path), uname_version="#1 SMP")
    assert facts["isolated"] is None and facts["nohz_full"] is None and facts["idle_driver"] is None
    assert facts["irqs"] is None and facts["irqs_movable"] is None
    assert facts["per_cpu"] == [{"cpu": 0, "idle_states": None, "idle_deepest_us": None, "governor": None,
                                 "irqs": None}]
    assert facts["preempt"] == "none/voluntary"
    assert lacks(facts, [0]) == ["kernel none/voluntary, not PREEMPT_RT (a -rt kernel, e.g. Debian's "
                                 "linux-image-rt-amd64)"]  # the unknowns are not lacks ...
    text = describe(facts, [0])  # ... but the line says they are unknown
    assert "isolated unknown" in text and "nohz_full unknown" in text and "governor unknown" in text
    with pytest.raises(ValueError, match="realtime.cpu_affinity"):
        read_facts([], str(tmp_path))


def test_the_preemption_model_from_the_uname_version(tmp_path):
    for version, model in (("#1 SMP PREEMPT_RT Debian", "PREEMPT_RT"), ("#1 SMP PREEMPT_DYNAMIC", "PREEMPT_DYNAMIC"),
                           ("#1 SMP PREEMPT Thu", "PREEMPT"), ("#1 SMP Debian", "none/voluntary")):
        assert cpucore.preempt_model(str(tmp_path), version) == model


def test_an_isolated_rt_core_lacks_nothing_and_a_shared_one_each_fix(tmp_path):
    # irqaffinity=0-2: the IRQ allowed anywhere runs on CPU 0; the one pinned to CPU 3 (the CAN controller's) stays
    good = read_facts([3], make_tree(tmp_path / "good", irqs=(("0", "0-3"), ("3", "3"))), uname_version="")
    assert lacks(good, [3]) == []
    assert describe(good, [3]) == ("CPU 3: isolated, nohz_full, PREEMPT_RT, idle intel_idle (deepest 1 µs), "
                                   "governor performance, 1 IRQ")
    shared = read_facts([3], make_tree(tmp_path / "shared", isolated="\n", nohz_full="\n", rt="0\n",
                                       governor="powersave\n", states=(("POLL", 0, 0), ("C6", 133, 0))),
                        uname_version="#1 SMP PREEMPT_DYNAMIC")
    got = lacks(shared, [3])
    assert got == ["not isolated (kernel command line isolcpus=, or a cgroup cpuset partition)",
                   "not nohz_full (nohz_full=)",
                   "kernel PREEMPT_DYNAMIC, not PREEMPT_RT (a -rt kernel, e.g. Debian's linux-image-rt-amd64)",
                   "idle states up to 133 µs exit latency (realtime.cpu_dma_latency_us, or disable them)",
                   "cpufreq governor powersave (performance)",
                   "1 IRQ may run there (irqaffinity=, or /proc/irq/N/smp_affinity_list)"]
    # a PM QoS request below the deep state's exit latency keeps the CPU out of it: no idle lack
    held = lacks(shared, [3], dma_latency_us=10)
    assert not any("idle states" in x for x in held) and len(held) == len(got) - 1
    assert any("idle states" in x for x in lacks(shared, [3], dma_latency_us=200))  # above it: no effect


def test_the_record_names_the_lacks_or_describes_the_core(tmp_path):
    shared = make_tree(tmp_path / "shared", isolated="\n")
    r = report({"cpu_affinity": [3], "cpu_dma_latency_us": None}, root=shared)
    assert r["knob"] == "control_core" and r["requested"] == [3] and not r["applied"]
    assert r["detail"] == ("CPU 3 shares its core: not isolated (kernel command line isolcpus=, or a cgroup cpuset "
                           "partition); 1 IRQ may run there (irqaffinity=, or /proc/irq/N/smp_affinity_list) "
                           "(docs/service.md, The control core)")
    assert r["lacks"] and r["facts"]["isolated"] == []
    ok = report({"cpu_affinity": [3]}, root=make_tree(tmp_path / "own", irqs=(("3", "3"),)))
    assert ok["applied"] and ok["lacks"] == [] and ok["detail"].startswith("CPU 3: isolated, nohz_full, PREEMPT_RT")
    none = report({"cpu_affinity": None}, root=shared)
    assert none["requested"] is None and not none["applied"] and none["detail"] == "not requested (no cpu_affinity)"


def test_apply_reports_the_control_core_after_the_knobs():
    out = realtime.apply({}, gc_too=False)
    assert out[-1]["knob"] == "control_core" and out[-1]["requested"] is None  # no cpu_affinity: no event


def test_the_bench_prints_the_loop_cpu_line_under_the_interpreter(capsys, tmp_path):
    from amrd.bench.robot import control_core, print_robot

    ip = {"executable": "/usr/bin/python3", "version": "3.11.2", "build": "static", "speed_us": 100.0, "note": ""}
    shared = control_core(3, make_tree(tmp_path / "shared", isolated="\n", nohz_full="\n"))
    own = control_core(3, make_tree(tmp_path / "own", irqs=(("3", "3"),)))
    for core in (shared, own):
        print_robot({"seconds": 1.0, "rows": {}, "loop_cpu": 3, "nodes_cpus": [0], "interpreter": ip,
                     "control_core": core})
    lines = capsys.readouterr().out.splitlines()
    first, second = (i for i, x in enumerate(lines) if x.startswith("    on /usr/bin/python3"))
    assert lines[first + 1] == ("    loop CPU 3: shares its core (not isolated; not nohz_full; 1 IRQ may run there): "
                                "the targets assume an isolated core")
    assert lines[second + 1] == ("    loop CPU 3: isolated, nohz_full, PREEMPT_RT, idle intel_idle (deepest 1 µs), "
                                 "governor performance, 1 IRQ")


def test_amrctl_status_names_a_shared_core_on_its_realtime_row(tmp_path):
    from amrd.ctl.status import status_summary

    r = report({"cpu_affinity": [3]}, root=make_tree(tmp_path, isolated="\n"))
    (row,) = [x for x in status_summary({"state": "IDLE", "realtime": [r]}) if x.lstrip().startswith("realtime")]
    assert row.split(None, 1)[1] == ("control_core: CPU 3 shares its core: not isolated (kernel command line "
                                     "isolcpus=, or a cgroup cpuset partition); 1 IRQ may run there (irqaffinity=, "
                                     "or /proc/irq/N/smp_affinity_list) (docs/service.md, The control core) "
                                     "(not applied)")


def test_the_bench_puts_its_loop_on_the_isolated_cpu_and_the_rest_elsewhere(tmp_path):
    import os

    from amrd.bench.common import loop_cpu, other_cpus

    cpus = sorted(os.sched_getaffinity(0))
    assert loop_cpu(make_tree(tmp_path / "own", isolated="7\n")) == 7  # isolated: not inherited, taken
    assert loop_cpu(make_tree(tmp_path / "shared", isolated="\n")) == cpus[0]
    assert other_cpus(7) == cpus and other_cpus(cpus[0]) == (cpus[1:] or cpus)


@pytest.mark.skipif(len(__import__("os").sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_the_control_thread_takes_a_cpu_its_inherited_affinity_leaves_out():
    """A process systemd starts on a kernel with isolcpus= inherits the housekeeping CPUs only: cpu_affinity still
    takes the isolated one (in a thread of its own here, so the test's process keeps its CPUs)."""
    import os
    import threading

    first, last = sorted(os.sched_getaffinity(0))[0], sorted(os.sched_getaffinity(0))[-1]
    got = {}

    def body():
        os.sched_setaffinity(0, {last})  # the inherited mask without the control core
        got["r"] = realtime.apply({"cpu_affinity": [first]}, gc_too=False)
        got["cpus"] = os.sched_getaffinity(0)

    t = threading.Thread(target=body)
    t.start()
    t.join(5.0)
    r = next(x for x in got["r"] if x["knob"] == "cpu_affinity")
    assert r["applied"] and r["detail"] == f"CPUs [{first}]" and got["cpus"] == {first}
    bad = realtime.apply({"cpu_affinity": [1023]}, gc_too=False)  # no such CPU: reported, never raised
    r = next(x for x in bad if x["knob"] == "cpu_affinity")
    assert not r["applied"] and "is online and in the process's cpuset" in r["detail"]


def test_the_loop_bench_puts_its_control_thread_on_the_isolated_cpu(monkeypatch):
    """The loop part's rig, as the robot rows: the control thread on the first isolated CPU, the selection worker
    on the last other CPU (and on a host without isolation, the first and the last CPU, as before)."""
    import os

    from amrd.bench import loop as loopbench
    from amrd.runtime import cpucore

    cpus = sorted(os.sched_getaffinity(0))
    monkeypatch.setattr(cpucore, "isolated_cpus", lambda root="/": [7])
    b, ctl, other = loopbench._rig_build(100.0, "cpucore-test", 1)
    rt = b.section("realtime")
    assert (ctl, other) == (7, cpus[-1]) and rt["cpu_affinity"] == [7] and rt["selection_cpu"] == [cpus[-1]]
    monkeypatch.setattr(cpucore, "isolated_cpus", lambda root="/": [])
    b, ctl, other = loopbench._rig_build(100.0, "cpucore-test", 1)
    assert (ctl, other) == (cpus[0], cpus[-1] if len(cpus) > 1 else cpus[0])
