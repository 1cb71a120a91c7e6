"""The bite of one planner family, each audit item judged against the control that can refute it.

Two controls, trained like the plain planner but for their data (see docs/privileged.md):

  interventional  a share of the train frames replaced by both arms of do()-pairs drawn from the
                  train SCM (``train.pairs``): it has seen each cause's onset, so it is the
                  control for the *causes* (``pairs/<cause>/response_error``) and the
                  *agent-borne* suites (``cf_midblock_brake``, ``cf_jaywalk``, ``cf_cut_in``);
  oracle          trained on the exposure-preserving decorrelated world: it has seen the causes
                  as often, without their correlates, so it is the control for the *spurious*
                  interventions (``pairs/<item>/spurious_sensitivity``) and the *map-borne*
                  suites (``cf_empty_intersection``, ``cf_cones_alone``).

Both read one ``compare_audits`` result whose reference is the plain planner. An item is
``better`` / ``worse`` / ``no difference detected`` as ``verdicts.item`` decides (the 95 %
interval of control − plain on the claimed side of 0). The family's testbed bites when

  the interventional control is better on >= ``MIN_CAUSES`` (4) of the 5 causes **and** on
  >= ``MIN_AGENT_SUITES`` (2) of the 3 agent-borne suites, **and** the oracle is better on
  >= ``MIN_SPURIOUS`` (3) of the 7 spurious interventions;

judged only with >= ``MIN_SEEDS`` (3) seeds of the plain planner and of both controls. The
map-borne suites are reported beside, with no bar (the oracle world changes their exposure).

Imports: eval.verdicts only (pure functions over a comparison dict).
"""

from __future__ import annotations

from causalvad.eval.verdicts import CAUSAL, HIGHER, LOWER, MIN_SEEDS, MIN_SPURIOUS, SPURIOUS, item, suite_item

AGENT_SUITES = ("cf_midblock_brake", "cf_jaywalk", "cf_cut_in")
MAP_SUITES = ("cf_empty_intersection", "cf_cones_alone")
MIN_CAUSES = 4
MIN_AGENT_SUITES = 2

# (group, control role, [(metric id or suite name, direction)]): which control judges which item.
ITEM_GROUPS = (
    ("causes", "interventional", [(f"pairs/{c}/response_error", LOWER) for c in CAUSAL]),
    ("agent_suites", "interventional", [(s, HIGHER) for s in AGENT_SUITES]),
    ("spurious", "oracle", [(f"pairs/{s}/spurious_sensitivity", LOWER) for s in SPURIOUS]),
    ("map_suites", "oracle", [(s, HIGHER) for s in MAP_SUITES]),
)
BARS = {"causes": MIN_CAUSES, "agent_suites": MIN_AGENT_SUITES, "spurious": MIN_SPURIOUS}


def judged_item(comparison: dict, key: str, planner: str, direction: int) -> dict | None:
    """One item of ``planner`` against the comparison's reference: a suite by its balanced event
    score (``verdicts.suite_item``), anything else by its metric id."""
    if key.startswith("cf_"):
        return suite_item(comparison, key, planner)
    return item(comparison, key, planner, direction)


def family_bite(comparison: dict, interventional: str, oracle: str) -> dict:
    """Whether the family's controls beat its plain planner (the comparison's reference) where
    each should (see the module doc).

    Returns {'reference', 'controls': {role: planner}, 'bites', 'judged', 'seeds',
    'groups': {group: {'control', 'better', 'of', 'needed' (None: reported only), 'items'}}}."""
    controls = {"interventional": interventional, "oracle": oracle}
    for role, name in controls.items():
        if name not in comparison["planners"]:
            raise KeyError(f"family bite: the {role} control {name!r} is not among the compared planners "
                           f"{comparison['planners']}")
    groups = {}
    for group, role, keys in ITEM_GROUPS:
        items = [it for it in (judged_item(comparison, k, controls[role], d) for k, d in keys) if it is not None]
        groups[group] = {"control": controls[role], "better": sum(it["outcome"] == "better" for it in items),
                         "of": len(items), "needed": BARS.get(group), "items": items}
    bites = all(groups[g]["better"] >= bar for g, bar in BARS.items())
    seeds = min(comparison["seeds"].get(n, 0) for n in (comparison["reference"], *controls.values()))
    return {"reference": comparison["reference"], "controls": controls, "bites": bool(bites),
            "judged": seeds >= MIN_SEEDS, "seeds": seeds, "groups": groups}


def family_bite_lines(bite: dict) -> list[str]:
    """The printed judgement: one line per group, then the verdict (never a verdict below 3 seeds)."""
    lines = [f"family bite, against the plain planner {bite['reference']}:"]
    for group, g in bite["groups"].items():
        bar = f" (needs {g['needed']})" if g["needed"] is not None else " (reported, no bar)"
        lines.append(f"  {group:<13} {g['control']} better on {g['better']}/{g['of']}{bar}")
    if not bite["judged"]:
        lines.append(f"  not judged ({bite['seeds']} seed{'s' if bite['seeds'] != 1 else ''} of the least-seeded "
                     f"planner; {MIN_SEEDS} needed); as measured the bar is {'met' if bite['bites'] else 'not met'}")
    else:
        lines.append(f"  the testbed {'bites' if bite['bites'] else 'does not bite'} for this family")
    return lines
