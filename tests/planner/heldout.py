"""The held-out template families: phrasings the tuning families (tests/planner/instructions.py) never use.

Written apart from the grammar work and not tuned on; bench/planner.py reports them as ``heldout_families``.
"""

from __future__ import annotations

from tests.planner.instructions import Family

HELD_OUT: tuple[Family, ...] = (
    (
        "h_fetch_polite",
        "fetch",
        (
            ("Would you be so kind as to bring {np} over to me?", "fetch"),
            ("Hey, can you grab me {np}?", "fetch"),
            ("I'd love {np} right now", "fetch"),
            ("Could I get {np}?", "fetch"),
        ),
    ),
    (
        "h_fetch_plain",
        "fetch",
        (
            ("Fetch {np} and give it to me", "fetch"),
            ("Go get me {np}, would you?", "fetch"),
            ("Please hand {np} over", "fetch"),
            ("Pass me {np}", "fetch"),
            ("I want you to bring {np} to me", "fetch"),
            ("{np}, please. I need it.", "fetch"),
        ),
    ),
    (
        "h_fetch_not",
        "fetch",
        (
            ("Get me a {label} but not the {not} one", "fetch_not"),
            ("I want the {label} that isn't {not}", "fetch_not"),
        ),
    ),
    (
        "h_place",
        "place",
        (
            ("Set {np} down on {fp}", "place"),
            ("Could you leave {np} on {fp}?", "place"),
            ("{np} goes on {fp}", "place"),
            ("Put {np} on top of {fp}", "place"),
            ("Stick {np} on {fp}", "place"),
        ),
    ),
    (
        "h_place_near",
        "place",
        (
            ("Place {np} near {anchor}", "beside"),
            ("Put {np} close to {anchor}", "beside"),
            ("Pop {np} in front of {anchor}", "beside"),
        ),
    ),
    (
        "h_move",
        "move",
        (
            ("Take {np} into the {room}", "move"),
            ("Move {np} over to the {room}", "move"),
            ("{np} needs to go to the {room}", "move"),
            ("Could you bring {np} into the {room}, please?", "move"),
            ("Carry {np} through to the {room}", "move"),
        ),
    ),
    (
        "h_goto",
        "goto",
        (
            ("Head to the {room}", "goto"),
            ("Go into the {room} please", "goto"),
            ("Can you go over to the {room}?", "goto"),
            ("Make your way to the {room}", "goto"),
            ("I'd like you to go to the {room}", "goto"),
            ("Drive to the {room}", "goto"),
        ),
    ),
    (
        "h_multi",
        "multi",
        (
            ("Head to the {room}, then bring {np} to me", "goto_fetch"),
            ("Go into the {room}. After that, fetch {np}.", "goto_fetch"),
            ("Put {np} on {fp}, and afterwards come back to me", "place_come"),
            ("Fetch me {np} and also put {np2} on {fp}", "fetch_place"),
            ("Before you bring me {np}, go to the {room}", "goto_fetch"),
        ),
    ),
    (
        "h_pronoun",
        "pronoun",
        (
            ("I left {np_a}. Could you bring it to me?", "fetch"),
            ("You'll find {np_a}. Take it to the {room}.", "move"),
            ("See {np}? Put it on {fp}.", "place"),
            ("Grab {np}, then hand it to me", "fetch"),
            ("Find {np}. Bring it over here.", "fetch"),
        ),
    ),
    (
        "h_ambiguous",
        "ambiguous",
        (
            ("Get me the {label}, please", "clarify"),
            ("Where is the {label}?", "clarify"),
            ("I want the {label}", "clarify"),
        ),
    ),
    (
        "h_impossible",
        "impossible",
        (
            ("Carry {fp} to me", "carry"),
            ("Lift {fp}", "carry"),
            ("Put {np} inside the {other}", "into"),
        ),
    ),
    (
        "h_absent",
        "absent",
        (
            ("I'd like the {absent} {label}", "absent"),
            ("Could you get the {absent} {label} for me?", "absent"),
        ),
    ),
    (
        "h_noisy",
        "noisy",
        (
            ("uhh bring me {np} pls", "fetch"),
            ("can u get {np}", "fetch"),
            ("put {np} onto {fp} thx", "place"),
        ),
    ),
)
