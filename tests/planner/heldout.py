"""Template families the tuning families (tests/planner/instructions.py) never use, written apart from the grammar.

``HELD_OUT`` is the blind set: no miss of it has been read while the grammar was worked on;
bench/planner.py reports it as ``heldout_families``. ``EXPOSED`` holds held-out sets whose misses have
been read to find what the grammar lacked: reported apart (``exposed_families``), no blind measure.
"""

from __future__ import annotations

from tests.planner.instructions import Family

EXPOSED: tuple[Family, ...] = (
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

EXPOSED_B: tuple[Family, ...] = (
    (
        "b_fetch_ask",
        "fetch",
        (
            ("Any chance you could bring me {np}?", "fetch"),
            ("Do you think you could fetch {np} for me?", "fetch"),
            ("Robot, I'd really like {np}.", "fetch"),
            ("Could you go and get {np}, please?", "fetch"),
        ),
    ),
    (
        "b_fetch_terse",
        "fetch",
        (
            ("{np} to me, please", "fetch"),
            ("Bring {np} over here.", "fetch"),
            ("Get {np} and bring it back to me", "fetch"),
            ("I'm going to need {np}", "fetch"),
            ("Would you hand me {np}?", "fetch"),
        ),
    ),
    (
        "b_fetch_not",
        "fetch",
        (
            ("Bring me a {label}, any but the {not} one", "fetch_not"),
            ("Not the {not} {label}, the other one, please bring it", "fetch_not"),
        ),
    ),
    (
        "b_place",
        "place",
        (
            ("Could you put {np} onto {fp}, please?", "place"),
            ("I'd like {np} on {fp}", "place"),
            ("Please place {np} on {fp}.", "place"),
            ("Move {np} so it's on {fp}", "place"),
            ("Take {np} and put it on {fp}", "place"),
        ),
    ),
    (
        "b_place_near",
        "place",
        (
            ("Put {np} down next to {anchor}", "beside"),
            ("Set {np} beside {anchor}, please", "beside"),
        ),
    ),
    (
        "b_move",
        "move",
        (
            ("Please take {np} to the {room}.", "move"),
            ("I want {np} in the {room}", "move"),
            ("Could {np} go to the {room}?", "move"),
            ("Bring {np} into the {room}", "move"),
        ),
    ),
    (
        "b_goto",
        "goto",
        (
            ("Go over to the {room}, please", "goto"),
            ("Could you head into the {room}?", "goto"),
            ("Move to the {room}", "goto"),
            ("Off you go to the {room}", "goto"),
            ("Navigate into the {room}", "goto"),
        ),
    ),
    (
        "b_multi",
        "multi",
        (
            ("Go to the {room} first, then bring me {np}", "goto_fetch"),
            ("Walk into the {room} and get me {np}", "goto_fetch"),
            ("Put {np} on {fp}. Then come here.", "place_come"),
            ("Bring me {np}, and then put {np2} on {fp}", "fetch_place"),
        ),
    ),
    (
        "b_pronoun",
        "pronoun",
        (
            ("There should be {np_a}. Could you bring it here?", "fetch"),
            ("Look for {np}. When you find it, bring it to me.", "fetch"),
            ("Pick up {np} and take it to the {room}", "move"),
            ("Take {np}. Put it on {fp}, please.", "place"),
            ("I think there's {np_a}. Can you put it on {fp}?", "place"),
        ),
    ),
    (
        "b_ambiguous",
        "ambiguous",
        (
            ("Could you pick up the {label}?", "clarify"),
            ("Hand me the {label}", "clarify"),
        ),
    ),
    (
        "b_impossible",
        "impossible",
        (
            ("Could you fetch {fp}?", "carry"),
            ("Grab {fp} for me", "carry"),
            ("Place {np} into the {other}", "into"),
        ),
    ),
    (
        "b_absent",
        "absent",
        (
            ("Get me the {absent} {label}", "absent"),
            ("Where's the {absent} {label}? Bring it to me.", "absent"),
        ),
    ),
    (
        "b_noisy",
        "noisy",
        (
            ("hey um, could ya bring me {np}", "fetch"),
            ("er pls put {np} on {fp}", "place"),
            ("go to the {room} and uh fetch {np}", "goto_fetch"),
        ),
    ),
)

EXPOSED += EXPOSED_B

EXPOSED_C: tuple[Family, ...] = (
    (
        "c_fetch",
        "fetch",
        (
            ("I could really use {np} right now", "fetch"),
            ("Please, bring {np} to me", "fetch"),
            ("Can you bring me over {np}?", "fetch"),
            ("Fetch {np}, would you", "fetch"),
            ("Mind getting me {np}?", "fetch"),
            ("Would you please go get {np} for me", "fetch"),
        ),
    ),
    (
        "c_fetch_not",
        "fetch",
        (
            ("Bring me the {label} - not the {not} one", "fetch_not"),
            ("I need a {label} other than the {not} one", "fetch_not"),
        ),
    ),
    (
        "c_place",
        "place",
        (
            ("Kindly put {np} on {fp}", "place"),
            ("Can {np} be put on {fp}?", "place"),
            ("Please move {np} onto {fp}", "place"),
            ("Leave {np} on {fp}, thanks", "place"),
            ("Put {np} up on {fp}", "place"),
        ),
    ),
    (
        "c_place_near",
        "place",
        (
            ("Can you place {np} by {anchor}?", "beside"),
            ("Put {np} right next to {anchor}", "beside"),
        ),
    ),
    (
        "c_move",
        "move",
        (
            ("Could you take {np} over to the {room}?", "move"),
            ("{np} should be in the {room}; could you take it there?", "move"),
            ("Move {np} into the {room}, please", "move"),
            ("Bring {np} along to the {room}", "move"),
        ),
    ),
    (
        "c_goto",
        "goto",
        (
            ("Could you go to the {room}?", "goto"),
            ("Please head into the {room}", "goto"),
            ("Go to the {room} now", "goto"),
            ("Drive over to the {room}", "goto"),
        ),
    ),
    (
        "c_multi",
        "multi",
        (
            ("Could you go to the {room} and then bring me {np}?", "goto_fetch"),
            ("First head to the {room}. Then get me {np}.", "goto_fetch"),
            ("Put {np} on {fp} and come back here", "place_come"),
            ("Hand me {np}, then place {np2} on {fp}", "fetch_place"),
        ),
    ),
    (
        "c_pronoun",
        "pronoun",
        (
            ("Grab {np} and bring it here", "fetch"),
            ("Pick {np} up and put it on {fp}", "place"),
            ("There is {np_a} - please take it to the {room}", "move"),
            ("You will see {np_a}. Bring it to me, please.", "fetch"),
            ("Get {np}. Then take it to the {room}.", "move"),
        ),
    ),
    (
        "c_ambiguous",
        "ambiguous",
        (
            ("Please bring the {label} to me", "clarify"),
            ("Can I have the {label}?", "clarify"),
        ),
    ),
    (
        "c_impossible",
        "impossible",
        (
            ("Please bring {fp} to me", "carry"),
            ("Pick {fp} up", "carry"),
            ("Put {np} into the {other}, please", "into"),
        ),
    ),
    (
        "c_absent",
        "absent",
        (
            ("Can I have the {absent} {label}?", "absent"),
            ("Please get the {absent} {label}", "absent"),
        ),
    ),
    (
        "c_noisy",
        "noisy",
        (
            ("um, bring me {np}, thanks", "fetch"),
            ("could you, er, put {np} on {fp}", "place"),
            ("i need {np} asap", "fetch"),
        ),
    ),
)

EXPOSED += EXPOSED_C

EXPOSED_D: tuple[Family, ...] = (
    (
        "d_fetch",
        "fetch",
        (
            ("Could you possibly bring {np} my way?", "fetch"),
            ("I'd appreciate it if you could get me {np}", "fetch"),
            ("Please can you fetch me {np}", "fetch"),
            ("Bring {np} please", "fetch"),
            ("Can you pass {np} to me?", "fetch"),
            ("Would you grab {np} for me, please?", "fetch"),
        ),
    ),
    (
        "d_fetch_not",
        "fetch",
        (
            ("Get me the {label}, but not the {not} one", "fetch_not"),
            ("Bring me a {label} that isn't the {not} one", "fetch_not"),
        ),
    ),
    (
        "d_place",
        "place",
        (
            ("Would you put {np} on {fp}?", "place"),
            ("Please set {np} onto {fp}", "place"),
            ("Put {np} onto {fp} for me", "place"),
            ("Place {np} back on {fp}, please", "place"),
        ),
    ),
    (
        "d_place_near",
        "place",
        (
            ("Put {np} near {anchor}, please", "beside"),
            ("Could you set {np} next to {anchor}?", "beside"),
        ),
    ),
    (
        "d_move",
        "move",
        (
            ("Please carry {np} to the {room}", "move"),
            ("Take {np} over to the {room}, please", "move"),
            ("Can you move {np} to the {room}?", "move"),
            ("I'd like {np} moved to the {room}", "move"),
        ),
    ),
    (
        "d_goto",
        "goto",
        (
            ("Please go to the {room}", "goto"),
            ("Can you head over to the {room}?", "goto"),
            ("Go on into the {room}", "goto"),
        ),
    ),
    (
        "d_multi",
        "multi",
        (
            ("Go to the {room}, and bring me {np}", "goto_fetch"),
            ("Head into the {room} and fetch {np} for me", "goto_fetch"),
            ("Place {np} on {fp}, then come over here", "place_come"),
            ("Get me {np}. Also, put {np2} on {fp}.", "fetch_place"),
        ),
    ),
    (
        "d_pronoun",
        "pronoun",
        (
            ("Take {np} and bring it to me", "fetch"),
            ("Pick up {np}, then put it on {fp}", "place"),
            ("There's {np_a}. Can you bring it over?", "fetch"),
            ("Find {np} and put it on {fp}", "place"),
            ("Grab {np}. Take it to the {room}, please.", "move"),
        ),
    ),
    (
        "d_ambiguous",
        "ambiguous",
        (
            ("Please fetch the {label}", "clarify"),
            ("Bring the {label} here", "clarify"),
        ),
    ),
    (
        "d_impossible",
        "impossible",
        (
            ("Can you pick up {fp}?", "carry"),
            ("Fetch {fp}", "carry"),
            ("Could you put {np} in the {other}?", "into"),
        ),
    ),
    (
        "d_absent",
        "absent",
        (
            ("Bring the {absent} {label} to me", "absent"),
            ("I need the {absent} {label}, please", "absent"),
        ),
    ),
    (
        "d_noisy",
        "noisy",
        (
            ("uh, could you bring me {np}", "fetch"),
            ("put {np} on {fp}, um, please", "place"),
            ("hmm, i'd like {np}", "fetch"),
        ),
    ),
)

EXPOSED += EXPOSED_D

HELD_OUT: tuple[Family, ...] = (
    (
        "e_fetch",
        "fetch",
        (
            ("Can you get {np} for me?", "fetch"),
            ("Please could you bring over {np}", "fetch"),
            ("I would like you to fetch {np}", "fetch"),
            ("Hand {np} to me, please", "fetch"),
            ("Go fetch {np} for me", "fetch"),
            ("Could I have {np}, please?", "fetch"),
        ),
    ),
    (
        "e_fetch_not",
        "fetch",
        (
            ("I want the {label}, not the {not} one", "fetch_not"),
            ("Fetch the {label} except the {not} one", "fetch_not"),
        ),
    ),
    (
        "e_place",
        "place",
        (
            ("Can you put {np} on {fp}, please?", "place"),
            ("Set {np} on {fp}", "place"),
            ("Move {np} over to {fp}", "place"),
            ("Would you place {np} on {fp}?", "place"),
        ),
    ),
    (
        "e_place_near",
        "place",
        (
            ("Place {np} next to {anchor}", "beside"),
            ("Leave {np} beside {anchor}", "beside"),
        ),
    ),
    (
        "e_move",
        "move",
        (
            ("Could you bring {np} to the {room}?", "move"),
            ("Take {np} to the {room} for me", "move"),
            ("Please move {np} into the {room}", "move"),
            ("Carry {np} over to the {room}, please", "move"),
        ),
    ),
    (
        "e_goto",
        "goto",
        (
            ("Go over to the {room}", "goto"),
            ("Can you navigate to the {room}, please?", "goto"),
            ("Head into the {room}, please", "goto"),
        ),
    ),
    (
        "e_multi",
        "multi",
        (
            ("Go into the {room}, then get me {np}", "goto_fetch"),
            ("Drive to the {room} and fetch me {np}", "goto_fetch"),
            ("Set {np} on {fp} and then come to me", "place_come"),
            ("Bring me {np}, then place {np2} on {fp}", "fetch_place"),
        ),
    ),
    (
        "e_pronoun",
        "pronoun",
        (
            ("Pick up {np} and hand it to me", "fetch"),
            ("Find {np}, then take it to the {room}", "move"),
            ("Grab {np} and set it on {fp}", "place"),
            ("There is {np_a}. Please put it on {fp}.", "place"),
            ("Get {np} and bring it here, please", "fetch"),
        ),
    ),
    (
        "e_ambiguous",
        "ambiguous",
        (
            ("Get the {label}, please", "clarify"),
            ("Pass me the {label}", "clarify"),
        ),
    ),
    (
        "e_impossible",
        "impossible",
        (
            ("Hand me {fp}", "carry"),
            ("Please grab {fp}", "carry"),
            ("Set {np} inside the {other}", "into"),
        ),
    ),
    (
        "e_absent",
        "absent",
        (
            ("Hand me the {absent} {label}", "absent"),
            ("Could I have the {absent} {label}?", "absent"),
        ),
    ),
    (
        "e_noisy",
        "noisy",
        (
            ("um could you get me {np}", "fetch"),
            ("uh place {np} on {fp} please", "place"),
            ("er, bring me {np}", "fetch"),
        ),
    ),
)
