"""Routes enumerated from the topology: Table I for the paper, and a larger corridor."""

from __future__ import annotations

import json

from mixflow import kept_routes, load_scenario
from mixflow.cli import main

from .conftest import CORRIDOR, PAPER


def table_one(i, j):
    """Table I of the paper, for the regions i, j and the directions E_ij, E_ji."""
    Eij, Eji = f"E{i[-1]}{j[-1]}", f"E{j[-1]}{i[-1]}"
    return {
        (i,),
        (i, j),
        (i, Eij, j),
        (i, Eij),
        (i, j, Eij),
        (i, Eji),
        (Eij, i),
        (Eij, j),
        (Eij, i, j),
        (Eij,),
    }


def test_paper_routes_are_table_one():
    routes = {r.nodes for r in kept_routes(load_scenario(PAPER))}
    expected = table_one("SR1", "SR2") | table_one("SR2", "SR1")
    assert len(expected) == 20
    assert routes == expected
    assert ("SR1", "SR2", "E21") not in routes  # drives past SR1 again


def test_alternatives_paper(paper_spec):
    alts = {od: len(r) for od, r in zip(paper_spec.od_pairs, paper_spec.od_route_index, strict=True) if len(r) > 1}
    assert alts == {
        ("SR1", "SR2"): 2,
        ("SR1", "E12"): 2,
        ("SR2", "SR1"): 2,
        ("SR2", "E21"): 2,
        ("E12", "SR2"): 2,
        ("E21", "SR1"): 2,
    }
    # the first route of each OD is the shorter one (the paper's theta-hat is on it)
    for routes in paper_spec.od_route_index:
        lens = [len(paper_spec.routes[y].nodes) for y in routes]
        assert lens == sorted(lens)


def test_corridor_rules_and_multinomial():
    routes = kept_routes(load_scenario(CORRIDOR))
    exp = {"EWE", "EEW"}
    for r in routes:
        assert sum(n in exp for n in r.nodes) <= 1  # expressway at most once
        regions = [n for n in r.nodes if n not in exp]
        assert len(regions) == len(set(regions))  # no region visited twice
    west_east = [r.nodes for r in routes if r.origin == "West" and r.destination == "East"]
    assert set(west_east) == {
        ("West", "Centre", "East"),
        ("West", "EWE", "East"),
        ("West", "Centre", "EWE", "East"),
        ("West", "EWE", "Centre", "East"),
    }
    # exiting into East drives past Centre: no coming back to Centre afterwards
    assert ("West", "EWE", "East", "Centre") not in {r.nodes for r in routes}


def test_routes_json_cli(capsys):
    assert main(["routes", str(PAPER), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert ["SR1", "E12", "SR2"] in out and ["E12"] in out and len(out) == 20


def test_loading_and_compiling_search_the_routes_once(monkeypatch):
    """The route search (which grows with the network) runs once for a scenario loaded and compiled: the check
    on loading and the layout of the spec share it; a second scenario object is searched anew."""
    import mixflow.model.topology as topo
    from mixflow import compile_spec, load_scenario

    calls = []
    real = topo.choose_routes
    monkeypatch.setattr(topo, "choose_routes", lambda sc, ods=None: calls.append(sc) or real(sc, ods))
    sc = load_scenario(PAPER)
    spec = compile_spec(sc)
    assert len(calls) == 1 and len(spec.routes) == len(real(sc).routes)
    compile_spec(load_scenario(PAPER))
    assert len(calls) == 2
