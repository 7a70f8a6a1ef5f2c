"""The `rules` backend: an offline, deterministic parser from an instruction to an AVO plan.

The rules are the contract of issue 2: verb synonyms (lexicon.py), grasp-before-act with gripper state,
`it`/`them` for the last manipulated object, verbless clauses repeating the previous verb, clause splitting,
and noun phrases taken as written (no list of known objects).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

from funcanon.decompose import lexicon as lx
from funcanon.decompose.errors import DecomposeError
from funcanon.schemas import GRIPPER, RELEASE_AFTER, AVOStep, Plan

DEFAULT_SUPPORT = "table"  # where place / lift go when the instruction names no target
_PRONOUN_MARK = "\0it"


@dataclass(frozen=True)
class Clause:
    """One parsed clause. `patient` is what the verb moves or holds, `target` what receives it, `source`
    the held thing that acts (the pouring container, the watering can, the pushing tool)."""

    verb: str
    lemma: str
    text: str
    patient: str | None = None
    target: str | None = None
    source: str | None = None
    verbless: bool = False
    bare: bool = False  # a single noun phrase, no prepositions


def _strip_lead_ins(tokens: list[str]) -> list[str]:
    changed = True
    while changed and tokens:
        changed = False
        for phrase in lx.LEAD_INS:
            if tuple(tokens[: len(phrase)]) == phrase:
                tokens = tokens[len(phrase) :]
                changed = True
                break
    return tokens


def _split_clauses(text: str) -> list[list[str]]:
    """Clauses as token lists, fillers and lead-ins removed."""
    clauses: list[list[str]] = []
    for chunk in lx.clause_chunks(text):
        current: list[str] = []
        i = 0
        while i < len(chunk):
            matched = next(
                (p for p in lx.SPLIT_PHRASES if tuple(chunk[i : i + len(p)]) == p
                 and not (p == ("next",) and chunk[i + 1 : i + 2] == ["to"])),
                None,
            )
            if matched:
                clauses.append(current)
                current = []
                i += len(matched)
            else:
                current.append(chunk[i])
                i += 1
        clauses.append(current)
    out = []
    for tokens in clauses:
        tokens = _strip_lead_ins([t for t in tokens if t not in lx.FILLER_WORDS])
        if tokens:
            out.append(tokens)
    return out


def _noun_phrase(tokens: list[str]) -> str | None:
    """A noun phrase as written, without determiners, quantities and trailing particles; pronouns marked."""
    words = list(tokens)
    while words and words[-1] in lx.PARTICLES:
        words.pop()
    if len(words) == 1 and words[0] in lx.PRONOUNS:
        return _PRONOUN_MARK
    while words and (words[0] in lx.DETERMINERS or words[0].isdigit()):
        words.pop(0)
    if len(words) > 2 and (words[0] == "contents" or words[0] in lx.PART_WORDS) and words[1] == "of":
        words = words[2:]  # "the contents of the kettle", "the handle of the mug"
        while words and words[0] in lx.DETERMINERS:
            words.pop(0)
    if not words:
        return _PRONOUN_MARK if tokens and tokens[-1] in lx.PRONOUNS else None
    return " ".join(words)


def _phrases(tokens: list[str]) -> tuple[str | None, list[tuple[str, str]]]:
    """Split the words after a verb into a head noun phrase and (preposition, noun phrase) pairs."""
    head: list[str] = []
    pairs: list[tuple[str, list[str]]] = []
    i = 0
    while i < len(tokens):
        prep = next((p for p in lx.PREPOSITIONS if tuple(tokens[i : i + len(p)]) == p), None)
        if prep is not None:
            pairs.append((" ".join(prep), []))
            i += len(prep)
            continue
        (pairs[-1][1] if pairs else head).append(tokens[i])
        i += 1
    found = [(p, np) for p, words in pairs if (np := _noun_phrase(words)) is not None]
    return _noun_phrase(head), found


def _first(pairs: list[tuple[str, str]], preps: frozenset[str]) -> str | None:
    return next((np for p, np in pairs if p in preps), None)


def _last(pairs: list[tuple[str, str]], preps: frozenset[str]) -> str | None:
    return next((np for p, np in reversed(pairs) if p in preps), None)


def _is_contents(np: str | None) -> bool:
    return np is not None and np.split()[-1] in lx.CONTENTS


def _parse_clause(tokens: list[str], verb: str, lemma: str, text: str) -> Clause:
    """Assign the noun phrases after the verb to roles, by the verb's surface pattern."""
    rest = list(tokens)
    while rest and rest[0] in lx.PARTICLES and rest[:2] != ["out", "of"]:
        rest.pop(0)
    head, pairs = _phrases(rest)
    bare = not pairs
    c = Clause(verb=verb, lemma=lemma, text=text, bare=bare)
    if verb == "grasp":
        dest = _last(pairs, lx.TRANSPORT_PREPS)
        if dest is not None:  # "take the cup to the sink" is a transport
            return replace(c, verb="place", patient=head, target=dest)
        return replace(c, patient=head)
    if verb in RELEASE_AFTER:
        return replace(c, patient=head, target=_last(pairs, lx.DESTINATION_PREPS))
    if verb == "pour":
        if lemma == "fill":  # fill Y from X / fill Y with X / fill Y with water from X
            tool = _first(pairs, lx.TOOL_PREPS)
            source = _first(pairs, lx.SOURCE_PREPS) or (None if _is_contents(tool) else tool)
            return replace(c, target=head, source=source)
        source = _first(pairs, lx.SOURCE_PREPS) or _first(pairs, lx.TOOL_PREPS)
        dests = [np_ for p, np_ in pairs if p in lx.DESTINATION_PREPS]
        if source is None and not _is_contents(head):
            source = head  # "pour the cup into the bowl", "empty the jug into the sink"
        elif source is None and len(dests) >= 2 and pairs[0][0] in ("in", "inside"):
            source = dests[0]  # "pour the water in the teapot into the mug"
        return replace(c, target=_last(pairs, lx.DESTINATION_PREPS), source=source)
    if verb == "water":
        tool = _first(pairs, lx.TOOL_PREPS)
        source = _first(pairs, lx.SOURCE_PREPS) or (None if _is_contents(tool) else tool)
        return replace(c, target=head, source=source)
    if verb == "lift":
        return replace(c, patient=head, target=_last(pairs, lx.DESTINATION_PREPS | lx.SOURCE_PREPS))
    # push X [to Y] [with Z]
    return replace(c, patient=head, source=_first(pairs, lx.TOOL_PREPS))


def _parse(tokens: list[str], previous: Clause | None) -> Clause | None:
    text = " ".join(tokens)
    if tokens[0] in ("use", "using"):  # "use X to <clause>": X acts
        if "to" in tokens[1:]:
            k = tokens.index("to", 1)
            inner = _parse(tokens[k + 1 :], previous) if tokens[k + 1 :] else None
            tool = _noun_phrase(tokens[1:k])
            if inner is not None and tool is not None and inner.verb in ("pour", "water", "push"):
                return replace(inner, source=tool, text=text)
            return inner
        return None
    form = lx.VERB_FORMS.get(tokens[0])
    if form is not None:
        return _parse_clause(tokens[1:], form[0], form[1], text)
    if previous is None or tokens[0] in lx.OTHER_VERBS:
        return None
    c = _parse_clause(tokens, lx.VERB_FORMS[previous.lemma][0], previous.lemma, text)
    if c.bare and previous.verb == "pour":  # "pour from the kettle into the cup and the bowl"
        c = replace(c, target=c.source or c.target, source=None)
    return replace(
        c,
        verb=previous.verb if c.bare else c.verb,
        patient=c.patient or previous.patient,
        target=c.target or previous.target,
        source=c.source or previous.source,
        verbless=True,
    )


def parse_clauses(instruction: str) -> tuple[list[Clause], list[str]]:
    """Parse an instruction into clauses; returns the clauses and warnings for ignored text."""
    token_clauses = _split_clauses(instruction)
    clauses: list[Clause] = []
    warnings: list[str] = []
    for tokens in token_clauses:
        c = _parse(tokens, clauses[-1] if clauses else None)
        if c is None:
            other = tokens[0] in lx.OTHER_VERBS
            why = f"'{tokens[0]}' is not one of the primitives" if other else "no manipulation verb"
            warnings.append(f"ignored '{' '.join(tokens)}': {why}")
        else:
            clauses.append(c)
    # "put the cup and the bowl in the sink": a missing target comes from the verbless clauses after it
    for i, c in enumerate(clauses):
        if c.target is None:
            j = i + 1
            while j < len(clauses) and clauses[j].verbless:
                if clauses[j].target is not None:
                    clauses[i] = replace(c, target=clauses[j].target)
                    break
                j += 1
    return clauses, warnings


Grounder = Callable[[str], str]


class _Planner:
    """Turns clauses into steps while tracking what the gripper holds and what was manipulated last."""

    def __init__(self, ground: Grounder) -> None:
        self.ground = ground
        self.steps: list[AVOStep] = []
        self.held: str | None = None
        self.last: str | None = None

    def name(self, np: str | None, what: str, clause: Clause) -> str:
        if np is None:
            raise DecomposeError(f"'{clause.text}': {what} is missing")
        if np == _PRONOUN_MARK:
            if self.last is None:
                raise DecomposeError(f"'{clause.text}': 'it' refers to nothing manipulated before")
            return self.last
        return self.ground(np)

    def add(self, action: str, actor: str, obj: str) -> None:
        self.steps.append(AVOStep(step=len(self.steps) + 1, action=action, actor=actor, object=obj))  # type: ignore[arg-type]

    def hold(self, obj: str) -> None:
        """Grasp `obj` unless the gripper already holds it (an explicit grasp is not repeated)."""
        if self.held != obj:
            self.add("grasp", GRIPPER, obj)
            self.held = obj

    def run(self, c: Clause) -> None:
        v = c.verb
        if v == "grasp":
            obj = self.name(c.patient, "the object to grasp", c)
            self.hold(obj)
            self.last = obj
        elif v in ("place", "insert", "stack", "lift"):
            if c.patient is None and self.held is not None:  # "put in the bowl": what the gripper holds
                obj = self.held
            else:
                obj = self.name(c.patient, f"the object to {c.lemma}", c)
            if c.target is None and v in ("place", "lift"):
                target = DEFAULT_SUPPORT
            else:
                target = self.name(c.target, f"where to {c.lemma} it", c)
            self.hold(obj)
            self.add(v, obj, target)
            self.held = obj if v == "lift" else None
            self.last = obj
        elif v in ("pour", "water"):
            if c.source is not None:
                src = self.name(c.source, "the container", c)
            elif self.held is not None:
                src = self.held
            elif v == "water":
                raise DecomposeError(f"'{c.text}': say what to water with ('water Y with X')")
            else:
                raise DecomposeError(f"'{c.text}': say which container to pour from ('pour from X into Y')")
            what = "what to water" if v == "water" else "where to pour"
            target = self.name(c.target, what, c)
            self.hold(src)
            self.add(v, src, target)
            self.last = src
        else:  # push
            obj = self.name(c.patient, "the object to push", c)
            if c.source is not None:
                tool = self.name(c.source, "the pushing tool", c)
                self.hold(tool)
                self.add("push", tool, obj)
            else:
                self.add("push", GRIPPER, obj)
            self.last = obj


def decompose_rules(instruction: str, ground: Grounder | None = None) -> Plan:
    """Decompose with the rules backend; `ground` maps each object phrase to a scene name."""
    clauses, warnings = parse_clauses(instruction)
    if not clauses:
        raise DecomposeError(
            f"no manipulation verb in '{instruction.strip()[:80]}': use one of grasp, place, insert, pour, "
            "water, stack, lift, push (or a synonym such as pick up, put, fill)"
        )
    planner = _Planner(ground or (lambda np: np))
    for c in clauses:
        planner.run(c)
    return Plan(task=lx.normalize_task(instruction), steps=planner.steps, warnings=warnings)
