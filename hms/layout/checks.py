"""The storage layouts' invariants, checked from the files (the ``storage_layouts`` asset checks).

Houses follow their priors: binomial tests of each container's presence and chi-square tests of
its room against the priors table (``prior_fidelity_of``), and the structure of every house.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from hms.core.config import Profile
from hms.houses.fidelity import container_rooms
from hms.houses.plan import check_shard_files, layout_shards
from hms.world.scene_graph import House

#: a container's presence rate or room choice fails the layout check when the priors would
#: give data this far off with at most this probability (far beyond chance; the 95% intervals
#: are reported beside it, and about 1 in 20 containers falls outside its 95% interval by chance)
PRIOR_P_VALUE = 1e-3


#: objects per shelf in the paper's houses (about 118 objects over 14.7 shelves)
PAPER_OBJECTS_PER_SHELF = round(118 / 14.7, 2)


def prior_fidelity(houses: list[House], priors) -> dict:
    """How far the houses' containers follow their priors: per container the presence rate
    against 1 - absent_prob (exact binomial test, Clopper-Pearson 95% interval) and the rooms it
    stands in against its room probabilities (chi-square goodness of fit; exact multinomial
    would be needed below ~5 expected per room, so rooms with expected counts < 5 are pooled)."""
    return prior_fidelity_of(len(houses), container_rooms(houses), priors)


def prior_fidelity_of(n: int, rooms_by_prior: dict[str, Counter], priors) -> dict:
    """:func:`prior_fidelity` from the counts alone: ``n`` houses and, per container prior, its
    containers per room label (:func:`container_rooms`, summed over shards)."""
    from scipy.stats import binomtest, chisquare

    out = {}
    for cp in priors.containers:
        rooms = Counter(rooms_by_prior.get(cp.name, {}))
        k, p = sum(rooms.values()), 1.0 - cp.absent_prob
        row = {"houses": n, "present": k, "rate": round(k / n, 4) if n else None, "prior": round(p, 4)}
        if n:
            iv = binomtest(k, n).proportion_ci(0.95)  # Clopper-Pearson, of the observed rate
            if p in (0.0, 1.0):  # always or never: exact
                pv = 1.0 if k == round(p * n) else 0.0
            else:
                pv = float(binomtest(k, n, p).pvalue)
            row.update({"ci95": [round(iv.low, 4), round(iv.high, 4)], "within_ci95": bool(iv.low <= p <= iv.high),
                        "p_value": round(pv, 6)})
        if k:
            names = [r for r, _ in cp.rooms]
            obs = [rooms[r] for r in names]
            exp = [pr * k for _, pr in cp.rooms]
            extra = len(set(rooms) - set(names))  # a room the priors never name: always a failure
            # pool the rooms expected < 5 times into one cell
            big = [i for i, e in enumerate(exp) if e >= 5]
            small = [i for i in range(len(exp)) if i not in big]
            o2 = [obs[i] for i in big] + ([sum(obs[i] for i in small)] if small else [])
            e2 = [exp[i] for i in big] + ([sum(exp[i] for i in small)] if small else [])
            chi = None
            if len(o2) >= 2 and min(e2) > 0:
                res = chisquare(o2, e2)
                chi = {"statistic": round(float(res.statistic), 3), "dof": len(o2) - 1, "p_value": round(float(res.pvalue), 6)}
            row["rooms"] = {r: o for r, o in zip(names, obs)}
            row["rooms_chi2"] = chi
            row["rooms_unknown"] = extra
        out[cp.name] = row
    return out


def fidelity_markdown(fidelity_by_split: dict[str, dict]) -> str:
    """Markdown table of :func:`prior_fidelity` for both splits (asset metadata, docs/DATA.md)."""
    rows = ["| split | container | present | rate | prior | 95% interval | binomial p | rooms chi-square p |",
            "| --- | --- | ---: | ---: | ---: | --- | ---: | ---: |"]
    for split, fid in fidelity_by_split.items():
        for name, v in sorted(fid.items()):
            ci = v.get("ci95")
            chi = v.get("rooms_chi2")
            flag = "" if v.get("within_ci95", True) else " (outside)"
            rows.append(f"| {split} | {name} | {v['present']}/{v['houses']} | {v['rate']:.3f} | {v['prior']:.2f} | "
                        f"{'' if ci is None else f'{ci[0]:.3f}-{ci[1]:.3f}'}{flag} | {v.get('p_value', 1.0):.3g} | "
                        f"{'n/a' if not chi else format(chi['p_value'], '.3g')} |")
    return "\n".join(rows)


def check_layouts(houses: list[House], profile: Profile, split: str, priors=None,
                  held_out: set[str] | None = None) -> tuple[list[str], dict]:
    """House counts; 1-2 categories and the configured number of objects per shelf, only of the
    shelf's categories; no model twice on one shelf; a held-out model at most once in a test
    house; no empty container or room; with ``priors``: container presence and rooms as the
    priors say (see :func:`prior_fidelity` and ``PRIOR_P_VALUE``; presence not with
    ``generation.category_once_per_house``, which drops containers by design, and a container's
    room still follows its priors)."""
    g = profile.generation
    problems = []
    expected = g.train_graphs if split == "train" else g.test_graphs
    if len(houses) != expected:
        problems.append(f"{split}: {len(houses)} houses, profile asks for {expected}")
    per_shelf = []
    repeated = 0
    for h in houses:
        ids = Counter(o.id for o in h.objects())
        for oid, n in ids.items():
            if n > 1:
                problems.append(f"{h.id}: object id {oid} occurs {n} times")
        models = Counter(o.model_id for o in h.objects())
        repeated += sum(1 for n in models.values() if n > 1)
        if split == "test" and held_out:
            for mid, n in models.items():
                if n > 1 and mid in held_out:
                    problems.append(f"{h.id}: held-out model {mid} occurs {n} times (a test target must be unambiguous)")
        if not h.rooms:
            problems.append(f"{h.id}: no rooms")
        for r in h.rooms:
            if not r.containers:
                problems.append(f"{h.id}/{r.id}: room without containers")
            for c in r.containers:
                if not c.shelves:
                    problems.append(f"{h.id}/{c.id}: container without shelves")
                for s in c.shelves:
                    n = len(s.objects)
                    per_shelf.append(n)
                    cats = {cat for _, cat in s.categories}
                    if not 1 <= len(cats) <= 2:
                        problems.append(f"{h.id}/{s.id}: {len(cats)} categories")
                    if not g.objects_per_shelf[0] <= n <= g.objects_per_shelf[1]:
                        problems.append(f"{h.id}/{s.id}: {n} objects, outside {list(g.objects_per_shelf)}")
                    for mid, k in Counter(o.model_id for o in s.objects).items():
                        if k > 1:
                            problems.append(f"{h.id}/{s.id}: model {mid} occurs {k} times on one shelf")
                    for o in s.objects:
                        if o.category not in cats:
                            problems.append(f"{h.id}/{s.id}/{o.id}: category {o.category} not on this shelf")
    counts = [h.counts() for h in houses]
    summary = {
        "houses": len(houses),
        "mean_per_house": {k: round(float(np.mean([c[k] for c in counts])), 2) for k in counts[0]} if counts else {},
        "objects_per_shelf": {
            "min": int(min(per_shelf)), "mean": round(float(np.mean(per_shelf)), 2), "max": int(max(per_shelf)),
            "paper_mean": PAPER_OBJECTS_PER_SHELF,
            "histogram": {str(k): v for k, v in sorted(Counter(per_shelf).items())},
        } if per_shelf else {},
        "models_repeated_in_a_house": repeated,
    }
    if priors is not None and houses:
        fid = prior_fidelity(houses, priors)
        summary["priors"] = fid
        summary["containers_outside_ci95"] = sorted(k for k, v in fid.items() if not v.get("within_ci95", True))
        presence = not profile.generation.category_once_per_house  # that option drops containers by design
        summary["presence_tested"] = presence
        for name, v in fid.items():
            if presence and v.get("p_value", 1.0) < PRIOR_P_VALUE:
                problems.append(f"{split}: container {name} present in {v['present']}/{v['houses']} houses, "
                                f"prior {v['prior']} (binomial p = {v['p_value']:.2g})")
            chi = v.get("rooms_chi2")
            if chi and chi["p_value"] < PRIOR_P_VALUE:
                problems.append(f"{split}: container {name} in rooms {v['rooms']}, priors "
                                f"{dict(next(cp.rooms for cp in priors.containers if cp.name == name))} "
                                f"(chi-square p = {chi['p_value']:.2g})")
            if v.get("rooms_unknown"):
                problems.append(f"{split}: container {name} stands in a room its priors never name")
    return problems, summary


def check_files(profile: Profile) -> tuple[list[str], dict]:
    """Every file of the layouts stage against its shards' records (``layouts_files_intact``)."""
    return check_shard_files(profile, layout_shards)
