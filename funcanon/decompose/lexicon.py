"""Words of the rules backend: verb synonyms and their forms, fillers, prepositions, tokenisation.

Nothing here lists objects: an object is whatever noun phrase stands in a verb's slot.
"""

from __future__ import annotations

import re

# canonical verb <- surface lemmas (DESIGN.md's verb set; the synonym rules)
VERB_LEMMAS: dict[str, tuple[str, ...]] = {
    "grasp": ("grasp", "grab", "pick", "take", "hold", "get", "fetch", "seize"),
    "place": ("put", "place", "set", "move", "drop", "lay", "position", "bring", "return", "transfer", "deposit"),
    "insert": ("insert", "stick", "stuck", "nest", "slot", "plug"),
    "pour": ("pour", "fill", "empty", "decant"),
    "water": ("water", "irrigate"),
    "stack": ("stack", "pile"),
    "lift": ("lift", "raise", "hoist"),
    "push": ("push", "shove", "nudge", "slide"),
}

_IRREGULAR: dict[str, tuple[str, ...]] = {
    "take": ("took", "taken"),
    "hold": ("held",),
    "get": ("got", "gotten"),
    "bring": ("brought",),
    "lay": ("laid",),
    "stick": ("stuck",),
    "slide": ("slid",),
    "seize": ("seized",),
    "empty": ("empties", "emptied", "emptying"),
}


def _inflections(lemma: str) -> set[str]:
    """Regular English forms of a verb (3rd person, past, gerund), plus its irregular ones."""
    forms = {lemma, *_IRREGULAR.get(lemma, ())}
    forms.add(lemma + ("es" if lemma.endswith(("sh", "ch", "x", "s")) else "s"))
    if lemma.endswith("e"):
        stem_ed, stem_ing = lemma[:-1], lemma[:-1]
    elif re.fullmatch(r"[^aeiou]*[aeiou][bdgpt]", lemma):  # grab -> grabbed, put -> putting
        stem_ed = stem_ing = lemma + lemma[-1]
    else:
        stem_ed = stem_ing = lemma
    forms |= {stem_ed + "ed", stem_ing + "ing"}
    return forms


# surface form -> (canonical verb, lemma)
VERB_FORMS: dict[str, tuple[str, str]] = {
    form: (verb, lemma) for verb, lemmas in VERB_LEMMAS.items() for lemma in lemmas for form in _inflections(lemma)
}

# words that sequence clauses; "and" joins clauses too (a verbless clause repeats the last verb)
SPLIT_PHRASES: tuple[tuple[str, ...], ...] = (
    ("after", "that"), ("after", "this"), ("afterwards",), ("afterward",), ("then",), ("and",),
    ("finally",), ("lastly",), ("subsequently",), ("next",),
)

# dropped anywhere
FILLER_WORDS = frozenset(
    "please carefully gently slowly quickly kindly softly firmly safely properly neatly now just also "
    "first firstly second secondly third thirdly immediately again too ok okay".split()
)

# dropped at the start of a clause, repeatedly ("can you please ...", "the robot should ...")
LEAD_INS: tuple[tuple[str, ...], ...] = tuple(
    tuple(p.split())
    for p in (
        "i would like you to", "i want you to", "i need you to", "id like you to", "i want to", "i need to",
        "can you", "could you", "would you", "will you", "you should", "you need to", "you must", "you have to",
        "you can", "the robot should", "the robot must", "the robot", "robot", "go ahead", "try to",
        "make sure to", "be sure to", "proceed to", "lets", "let us", "to",
    )
)

# prepositions that end a noun phrase; longest first
PREPOSITIONS: tuple[tuple[str, ...], ...] = tuple(
    sorted(
        (
            tuple(p.split())
            for p in (
                "on top of", "in front of", "next to", "out of", "inside of", "off of", "in to", "on to",
                "close to", "away from", "in", "into", "inside", "on", "onto", "to", "from", "with", "using",
                "at", "over", "above", "under", "underneath", "below", "beside", "near", "behind", "off",
                "towards", "toward", "by", "via", "through", "for", "within", "atop", "between", "against",
            )
        ),
        key=len,
        reverse=True,
    )
)
DESTINATION_PREPS = frozenset(
    p for p in ("in", "into", "inside", "on", "onto", "to", "at", "over", "above", "under", "underneath", "below",
                "beside", "near", "behind", "towards", "toward", "within", "atop", "between", "against",
                "on top of", "in front of", "next to", "inside of", "in to", "on to", "close to")
)
# a grasp verb followed by one of these is a transport: "take the cup to the sink"
TRANSPORT_PREPS = frozenset(("to", "into", "onto", "in to", "on to", "towards", "toward"))
SOURCE_PREPS = frozenset(("from", "out of", "off", "off of", "away from"))
TOOL_PREPS = frozenset(("with", "using", "via"))

PARTICLES = frozenset("up down upside back away out over there here".split())
# "the handle of the mug" names the mug: the part is how it is held, not what is manipulated
PART_WORDS = frozenset("handle handles spout rim edge side top bottom neck base body opening".split())
DETERMINERS = frozenset(
    "the a an some this that these those my your our his her their its any all each both every few "
    "several one two three four five six seven eight nine ten".split()
)
PRONOUNS = frozenset(("it", "them", "itself", "themselves", "that", "this", "these", "those", "one"))

# verbs outside the primitive set: a clause that starts with one is reported and skipped, not misread
OTHER_VERBS = frozenset(
    "open close shut turn switch press wipe clean wash dry drink eat look wait go come stop say tell shake stir "
    "cut chop slice fold throw toss rotate spin flip hang unplug knock tap touch point watch find check".split()
)

# contents of a container, for "pour water into the cup" (the source is then the held container)
CONTENTS = frozenset(
    "water milk tea coffee juice wine beer soup liquid liquids oil sauce broth soda lemonade vinegar "
    "syrup cereal rice sugar flour beans sand contents".split()
)

_TOKEN = re.compile(r"[a-z0-9]+(?:['-][a-z0-9]+)*")
_CLAUSE_PUNCT = re.compile(r"[,;.!?:\n()\[\]]+")


def normalize_task(text: str) -> str:
    """The plan's `task`: the instruction lowercased, punctuation removed, whitespace collapsed."""
    t = text.lower().replace("\u2019", "'")
    t = re.sub(r"(?<=\w)'(?=\w)", "", t)  # don't -> dont
    t = re.sub(r"(?<=\w)-(?=\w)", "\0", t)  # keep in-word hyphens (t-shirt)
    t = re.sub(r"[^\w\s\0]|_", " ", t).replace("\0", "-")
    return " ".join(t.split())


def clause_chunks(text: str) -> list[list[str]]:
    """Split at punctuation, then tokenise each piece (possessive 's dropped, other apostrophes removed)."""
    chunks = []
    for piece in _CLAUSE_PUNCT.split(text.lower().replace("\u2019", "'")):
        tokens = [re.sub(r"'s$", "", t).replace("'", "") for t in _TOKEN.findall(piece)]
        if tokens:
            chunks.append(tokens)
    return chunks


def singular(word: str) -> str:
    """A plural noun's singular by the regular English rules (apples, boxes, cherries, knives)."""
    if len(word) <= 3 or word.endswith(("ss", "us", "is")):
        return word
    if word.endswith("ies"):
        return word[:-3] + "y"
    if word.endswith("ves"):
        return word[:-3] + "f"
    if word.endswith(("ches", "shes", "xes", "sses", "zes", "oes")):
        return word[:-2]
    if word.endswith("s"):
        return word[:-1]
    return word


def lemma_phrase(phrase: str) -> str:
    """A phrase compared by lemmas: lowercased words, each singular."""
    return " ".join(singular(w) for w in _TOKEN.findall(phrase.lower().replace("-", " ")))
