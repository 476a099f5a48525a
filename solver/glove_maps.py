"""Joint-name maps from glove and mocap skeleton exports onto the bones of :func:`solver.default_hand`.

A map says, for each iCap bone (``palm``, ``thumb_metacarpal`` ... ``little_distal``), which joint of the
export rotates that bone, as one or more *base names*: the joint name with its namespace (``mixamorig:``,
``mixamorig7:``, anything before the last ``:`` or ``|``) and its side token (``Right``/``Left`` as a
prefix or suffix, ``R_``/``L_``, ``_R``/``_L``, ``.R``/``.L``; any case) removed, lower-cased, with every
character that is not a letter or digit dropped (leading underscores are kept, so MakeHuman's helper
joint ``__Thumb1_R`` is not its ``Thumb1_R``).  ``mixamorig:RightHandIndex1`` -> ``handindex1``;
``finger2-1.R`` -> ``finger21``; ``R_INDEX_MCP`` -> ``indexmcp``.

The joint named for a bone is the BVH joint *at* that bone's proximal end, whose rotation channels turn
the bone (BVH joint ``RightHandIndex1`` sits at the index MCP and turns the proximal phalanx, so it maps
to ``index_proximal``).  The forearm is not named: it is the BVH parent of the palm joint.
Bones a map leaves out (most exports have no ring/little metacarpal joint) are held at 0.

Names were written from the vendors' documented or commonly seen exports; the ones marked
"unverified" below were written from memory of those exports and may need another alternative added
(a new export is one more entry here, or a dict passed as ``name_map``):

* ``mixamo``: Mixamo / Adobe, ``mixamorig:RightHand``, ``RightHandThumb1..3`` (Thumb1 at the CMC),
  ``RightHandIndex1..3`` (``...4`` are the tips).  Verified against Mixamo FBX/BVH skeletons.
* ``perception_neuron``: Noitom Axis Neuron BVH: Mixamo-like names plus ``RightInHandIndex`` ...
  ``RightInHandPinky`` metacarpal joints (the ring and little ones map to the mobile metacarpals).
* ``rokoko``: Rokoko Studio BVH (unverified): ``RightThumbProximal/Medial/Distal`` (proximal at the
  CMC), ``RightIndexProximal/Medial/Distal``, ``RightLittle...``; also the ``RightFinger1Metacarpal`` ...
  ``RightFinger5Distal`` numbering of its newer skeleton.
* ``manus``: Manus Core / SDK exports (unverified): ``Thumb_Metacarpal/Proximal/Distal``,
  ``Index_Proximal/Intermediate/Distal``, ``Ring_Metacarpal``, ``Pinky_...`` with an R/L side token.
* ``xsens``: Xsens MVN with finger tracking (unverified): ``RightFirstMC/PP/DP``,
  ``RightSecondPP/MP/DP`` ... ``RightFifthMC/PP/MP/DP``.
* ``unity_humanoid``: Unity / VRM humanoid bone names (``RightThumbProximal`` at the CMC,
  ``RightIndexIntermediate``), as exported by many Unity and VRM tools.
* ``unreal``: Unreal mannequin (``hand_r``, ``thumb_01_r``, ``index_01_r``, ``ring_metacarpal_r``),
  as Manus and Rokoko Unreal retargets write it.
* ``makehuman``: MakeHuman's default skeleton (``wrist.R``, ``finger1-1.R`` thumb CMC,
  ``finger2-1.R`` index MCP, ``metacarpal3.R`` ring metacarpal) and its game skeleton
  (``Hand_R``, ``Thumb1_R``, ``Index1_R``).  Verified against the MakeHuman BVH files.
* ``research``: landmark-style research exports: ``WRIST``, ``THUMB_CMC`` (or ``_TMC``), ``THUMB_MCP``,
  ``THUMB_IP``, ``INDEX_MCP``, ``INDEX_PIP``, ``INDEX_DIP``, ``RING_CMC``, ``PINKY_`` or ``LITTLE_``, each
  optionally with a degree-of-freedom suffix (``_FE``, ``_AA``, ``_FLEX``, ``_ABD``).
"""

from __future__ import annotations

__all__ = ["BONES", "NAME_MAPS"]

BONES = (
    "palm",
    "thumb_metacarpal",
    "thumb_proximal",
    "thumb_distal",
    "index_proximal",
    "index_middle",
    "index_distal",
    "middle_proximal",
    "middle_middle",
    "middle_distal",
    "ring_metacarpal",
    "ring_proximal",
    "ring_middle",
    "ring_distal",
    "little_metacarpal",
    "little_proximal",
    "little_middle",
    "little_distal",
)

_FINGERS = ("index", "middle", "ring", "little")
_PHALANGES = ("proximal", "middle", "distal")


def _numbered(palm, thumb, fingers, metacarpals=None):
    """A map whose thumb joints are ``thumb`` + 1..3 and finger joints ``fingers[f]`` + 1..3."""
    m = {"palm": list(palm)}
    for k, bone in enumerate(("thumb_metacarpal", "thumb_proximal", "thumb_distal")):
        m[bone] = [f"{t}{k + 1}" for t in thumb]
    for finger in _FINGERS:
        for k, ph in enumerate(_PHALANGES):
            m[f"{finger}_{ph}"] = [f"{t}{k + 1}" for t in fingers[finger]]
    for bone, names in (metacarpals or {}).items():
        m[bone] = list(names)
    return m


def _worded(palm, thumb, fingers, thumb_words, words, metacarpals=None):
    """A map whose joints are ``<finger word><phalanx word>``, e.g. ``index`` + ``medial``."""
    m = {"palm": list(palm)}
    for bone, ws in zip(("thumb_metacarpal", "thumb_proximal", "thumb_distal"), thumb_words):
        m[bone] = [f"{t}{w}" for t in thumb for w in ws]
    for finger in _FINGERS:
        for ph, ws in zip(_PHALANGES, words):
            m[f"{finger}_{ph}"] = [f"{t}{w}" for t in fingers[finger] for w in ws]
    for bone, names in (metacarpals or {}).items():
        m[bone] = list(names)
    return m


def _merge(*maps):
    """One map whose alternatives for each bone are those of ``maps``, in order."""
    out = {}
    for m in maps:
        for bone, names in m.items():
            out.setdefault(bone, []).extend(n for n in names if n not in out.get(bone, []))
    return out


def _research():
    suffixes = ("", "fe", "flex", "flexion", "aa", "abd")
    thumb = {"thumb_metacarpal": ("cmc", "tmc", "tm"), "thumb_proximal": ("mcp", "mp"), "thumb_distal": ("ip",)}
    m = {"palm": ["wrist", "wrist1", "hand"]}
    for bone, joints in thumb.items():
        m[bone] = [f"thumb{j}{s}" for j in joints for s in suffixes]
    words = {"index": ("index",), "middle": ("middle",), "ring": ("ring",), "little": ("pinky", "little")}
    for finger in _FINGERS:
        for ph, joint in zip(_PHALANGES, ("mcp", "pip", "dip")):
            m[f"{finger}_{ph}"] = [f"{w}{joint}{s}" for w in words[finger] for s in suffixes]
    m["ring_metacarpal"] = [f"ringcmc{s}" for s in suffixes]
    m["little_metacarpal"] = [f"{w}cmc{s}" for w in ("pinky", "little") for s in suffixes]
    return m


_MIXAMO_FINGERS = {"index": ("handindex",), "middle": ("handmiddle",), "ring": ("handring",), "little": ("handpinky",)}

NAME_MAPS = {
    "mixamo": _numbered(("hand",), ("handthumb",), _MIXAMO_FINGERS),
    "perception_neuron": _numbered(
        ("hand",),
        ("handthumb",),
        _MIXAMO_FINGERS,
        {"ring_metacarpal": ["inhandring"], "little_metacarpal": ["inhandpinky"]},
    ),
    "rokoko": _merge(
        _worded(
            ("hand",),
            ("thumb",),
            {"index": ("index",), "middle": ("middle",), "ring": ("ring",), "little": ("little", "pinky")},
            (("proximal",), ("medial",), ("distal",)),
            (("proximal",), ("medial",), ("distal",)),
            {"ring_metacarpal": ["ringmetacarpal"], "little_metacarpal": ["littlemetacarpal"]},
        ),
        _worded(
            (),
            ("finger1",),
            {f: (f"finger{i}",) for i, f in enumerate(_FINGERS, 2)},
            (("metacarpal",), ("proximal",), ("distal",)),
            (("proximal",), ("medial",), ("distal",)),
            {"ring_metacarpal": ["finger4metacarpal"], "little_metacarpal": ["finger5metacarpal"]},
        ),
    ),
    "manus": _worded(
        ("hand", "palm", "wrist"),
        ("thumb",),
        {"index": ("index",), "middle": ("middle",), "ring": ("ring",), "little": ("pinky", "little")},
        (("metacarpal",), ("proximal",), ("distal",)),
        (("proximal",), ("intermediate",), ("distal",)),
        {"ring_metacarpal": ["ringmetacarpal"], "little_metacarpal": ["pinkymetacarpal", "littlemetacarpal"]},
    ),
    "xsens": _worded(
        ("hand",),
        ("first",),
        {"index": ("second",), "middle": ("third",), "ring": ("fourth",), "little": ("fifth",)},
        (("mc",), ("pp",), ("dp",)),
        (("pp",), ("mp",), ("dp",)),
        {"ring_metacarpal": ["fourthmc"], "little_metacarpal": ["fifthmc"]},
    ),
    "unity_humanoid": _worded(
        ("hand",),
        ("thumb",),
        {"index": ("index",), "middle": ("middle",), "ring": ("ring",), "little": ("little",)},
        (("proximal",), ("intermediate",), ("distal",)),
        (("proximal",), ("intermediate",), ("distal",)),
    ),
    "unreal": _numbered(
        ("hand",),
        ("thumb0",),
        {"index": ("index0",), "middle": ("middle0",), "ring": ("ring0",), "little": ("pinky0",)},
        {"ring_metacarpal": ["ringmetacarpal"], "little_metacarpal": ["pinkymetacarpal"]},
    ),
    "makehuman": _numbered(
        ("wrist", "hand"),
        ("finger1", "thumb"),
        {
            "index": ("finger2", "index"),
            "middle": ("finger3", "middle"),
            "ring": ("finger4", "ring"),
            "little": ("finger5", "pinky"),
        },
        {"ring_metacarpal": ["metacarpal3"], "little_metacarpal": ["metacarpal4"]},
    ),
    "research": _research(),
}
