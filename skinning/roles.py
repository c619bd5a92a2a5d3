"""Joint roles: what each joint of any skeleton is (pelvis, thigh, forearm ...), by name or shape.

Alignment, the arm fit, ``metrics`` and ``render --focus`` ask for joints by role, so they work
on CMU ASF skeletons, the CMU BVH releases, Mixamo and game rigs alike. Roles are found, in
order of precedence:

1. an explicit map (``--joint-map FILE``: JSON or TOML, joint name -> role);
2. one table of naming families (:data:`FAMILIES`): names are compared case-blind, after
   dropping a namespace prefix (``mixamorig:``, ``mixamorig_``, ``Character1_``); the family
   that names the most joints wins (so ``LeftShoulder`` is an upper arm where the skeleton
   also has ``LeftCollar``, and a clavicle where it has ``LeftArm``);
3. the skeleton's structure (:func:`_by_structure`): the two lowest chains from the root are the
   legs, the highest the spine, neck and head, the two chains farthest to the sides the arms.

Role names (:data:`ROLES`): ``pelvis``, ``spine`` (every joint of the chain, bottom first),
``neck`` (likewise), ``head``, and per side (``left_``/``right_`` + ) ``hip`` (CMU's hip joint,
optional), ``thigh``, ``shin``, ``foot``, ``toes``, ``clavicle``, ``upper_arm``, ``forearm``,
``forearm_twist`` (CMU's wrist bone, which carries the forearm's twist; optional), ``hand``,
``fingers`` and ``thumb`` (optional). A joint's role names the segment it drives: the joint
whose rotation swings the thigh is the ``thigh`` (ASF ``lfemur``, BVH ``LeftUpLeg``).

The skeleton's left is +X and up +Y (the CMU frame, which BVH releases keep).
"""

from __future__ import annotations

import json
import os
import re

import numpy as np

from skinning.errors import MocapskinError

SIDES = ("left", "right")
#: Roles of one side, each ``left_`` or ``right_`` + one of these.
SIDE_ROLES = ("hip", "thigh", "shin", "foot", "toes", "clavicle", "upper_arm", "forearm", "forearm_twist",
              "hand", "fingers", "thumb")
#: Roles that may hold several joints (a chain, bottom first).
CHAINS = ("spine", "neck")
ROLES = ("pelvis", "spine", "neck", "head") + tuple(f"{s}_{r}" for s in SIDES for r in SIDE_ROLES)
#: Roles binding needs (with ``--align auto``): the limbs it measures and fits.
REQUIRED = tuple(f"{s}_{r}" for s in SIDES for r in ("thigh", "shin", "upper_arm", "forearm"))
#: Groups of roles a user may name at once (``--rest hands``, ``render --focus``).
GROUPS = {
    "hands": tuple(f"{s}_{r}" for s in SIDES for r in ("hand", "fingers", "thumb")),
    "fingers": tuple(f"{s}_{r}" for s in SIDES for r in ("fingers", "thumb")),
    "thumbs": tuple(f"{s}_thumb" for s in SIDES),
    "feet": tuple(f"{s}_{r}" for s in SIDES for r in ("foot", "toes")),
    "toes": tuple(f"{s}_toes" for s in SIDES),
    "elbows": tuple(f"{s}_forearm" for s in SIDES),
    "knees": tuple(f"{s}_shin" for s in SIDES),
}

# Naming families: role -> names, with {L} standing for the side's word in that family. A
# family's side words are (left, right) pairs tried in turn.
_CMU_ASF = {
    "pelvis": ("root",), "spine": ("lowerback", "upperback", "thorax"), "neck": ("lowerneck", "upperneck"),
    "head": ("head",), "hip": ("{l}hipjoint",), "thigh": ("{l}femur",), "shin": ("{l}tibia",),
    "foot": ("{l}foot",), "toes": ("{l}toes",), "clavicle": ("{l}clavicle",), "upper_arm": ("{l}humerus",),
    "forearm": ("{l}radius",), "forearm_twist": ("{l}wrist",), "hand": ("{l}hand",), "fingers": ("{l}fingers",),
    "thumb": ("{l}thumb",),
}
# The CMU BVH release in ../shared/data/bvh ("3dsMax-friendly", B. Hahne).
_CMU_BVH_MAX = {
    "pelvis": ("hips",), "spine": ("lowerback", "chest", "chest2", "chest3", "chest4"), "neck": ("lowerneck", "neck"),
    "head": ("head",), "hip": ("{l}hipjoint",), "thigh": ("{Left}hip",), "shin": ("{Left}knee",),
    "foot": ("{Left}ankle",), "toes": ("{Left}toe",), "clavicle": ("{Left}collar",),
    "upper_arm": ("{Left}shoulder",), "forearm": ("{Left}elbow",), "forearm_twist": ("{Left}wrist",),
    "hand": ("{l}hand",), "fingers": ("{l}fingers",), "thumb": ("{l}thumb",),
}
# The CMU "MotionBuilder-friendly" BVH release and Mixamo (after its mixamorig: prefix).
_MOTIONBUILDER = {
    "pelvis": ("hips",), "spine": ("lowerback", "spine", "spine1", "spine2", "spine3"),
    "neck": ("neck", "neck1", "neck2"), "head": ("head",), "hip": ("{l}hipjoint",),
    "thigh": ("{Left}upleg",), "shin": ("{Left}leg",), "foot": ("{Left}foot",),
    "toes": ("{Left}toebase", "{Left}toe"), "clavicle": ("{Left}shoulder",), "upper_arm": ("{Left}arm",),
    "forearm": ("{Left}forearm",), "forearm_twist": ("{Left}forearmroll", "{Left}forearmtwist"),
    "hand": ("{Left}hand",), "fingers": ("{Left}fingerbase", "{Left}handmiddle1"),
    "thumb": ("{l}thumb", "{Left}handthumb1"),
}
# Game rigs (Unreal's mannequin and the like): thigh_l, calf_l, upperarm_l ...
_GAME = {
    "pelvis": ("pelvis", "hips", "root"), "spine": ("spine_01", "spine_02", "spine_03", "spine_04", "spine_05"),
    "neck": ("neck_01", "neck_02", "neck"), "head": ("head",), "thigh": ("thigh_{l}",), "shin": ("calf_{l}",),
    "foot": ("foot_{l}",), "toes": ("ball_{l}", "toes_{l}"), "clavicle": ("clavicle_{l}",),
    "upper_arm": ("upperarm_{l}",), "forearm": ("lowerarm_{l}",), "forearm_twist": ("lowerarm_twist_01_{l}",),
    "hand": ("hand_{l}",), "fingers": ("middle_01_{l}",), "thumb": ("thumb_01_{l}",),
}
# Xsens MVN's own segment names (its BVH export): Pelvis, L5 ... T8, RightUpperLeg, LeftForeArm ...
_XSENS = {
    "pelvis": ("pelvis",), "spine": ("l5", "l3", "t12", "t8"), "neck": ("neck",), "head": ("head",),
    "thigh": ("{Left}upperleg",), "shin": ("{Left}lowerleg",), "foot": ("{Left}foot",), "toes": ("{Left}toe",),
    "clavicle": ("{Left}shoulder",), "upper_arm": ("{Left}upperarm",), "forearm": ("{Left}forearm",),
    "hand": ("{Left}hand",),
}
FAMILIES = {"cmu-asf": _CMU_ASF, "cmu-bvh": _CMU_BVH_MAX, "motionbuilder": _MOTIONBUILDER, "game": _GAME,
            "xsens": _XSENS}
_SIDE_WORDS = {"{l}": ("l", "r"), "{Left}": ("left", "right")}
#: Namespace prefixes dropped before matching: ``mixamorig:Hips``, ``mixamorig_Hips``, ``Character1_Hips``.
_PREFIX = re.compile(r"^(?:.*[:|]|mixamorig\d*_|character\d*_|bip\d*[ _])", re.IGNORECASE)


def plain_name(name: str) -> str:
    """``name`` without a namespace prefix, lower case, runs of white space as one space (what
    :data:`FAMILIES` compare: a BVH joint's name keeps its tabs and double spaces)."""
    return _PREFIX.sub("", " ".join(name.split())).lower()


def _family_names(table: dict) -> dict:
    """plain joint name -> role for one family."""
    names = {}
    for role, patterns in table.items():
        for pattern in patterns:
            marker = next((m for m in _SIDE_WORDS if m in pattern), None)
            if marker is None:
                names[pattern.lower()] = role
                continue
            for side, word in zip(SIDES, _SIDE_WORDS[marker]):
                names[pattern.replace(marker, word).lower()] = f"{side}_{role}"
    return names


_TABLES = {family: _family_names(table) for family, table in FAMILIES.items()}


def find_roles(names: tuple, parents: np.ndarray, rest_positions: np.ndarray, joint_map: dict | None = None) -> dict:
    """role -> tuple of joint indices (a chain bottom first; one joint for the others).

    Parameters
    ----------
    names : tuple of J str
    parents : (J,) int
    rest_positions : (J, 2, 3) float
        Start and end of every bone in the rest pose (Y up, left +X).
    joint_map : dict, optional
        joint name -> role, taking precedence over the tables for the joints it names.
    """
    plain = [plain_name(n) for n in names]
    best, best_hits = {}, 0
    for table in _TABLES.values():
        found = {}
        for j, name in enumerate(plain):
            role = table.get(name)
            if role is not None:
                found.setdefault(role, []).append(j)
        hits = sum(len(v) for v in found.values())
        if hits > best_hits:
            best, best_hits = found, hits
    roles = {r: tuple(v) if r in CHAINS else (v[0],) for r, v in best.items()}
    for side in SIDES:
        # A wrist with nothing below it is the hand (Xsens-style and other exports end the arm
        # at LeftWrist with an End Site): as a twist bone, the arm had no hand.
        twist = roles.get(f"{side}_forearm_twist")
        if twist and f"{side}_hand" not in roles and not np.any(np.asarray(parents) == twist[0]):
            roles[f"{side}_hand"] = roles.pop(f"{side}_forearm_twist")
    if any(f"{s}_{r}" not in roles for s in SIDES for r in ("thigh", "shin", "upper_arm", "forearm")):
        guessed = _by_structure(parents, rest_positions)
        for role, joints in guessed.items():
            roles.setdefault(role, joints)
    if joint_map:
        index = {n: j for j, n in enumerate(names)}
        for name, role in joint_map.items():
            for key in [k for k, v in roles.items() if index.get(name) in v]:
                roles[key] = tuple(j for j in roles[key] if j != index[name])
                if not roles[key]:
                    del roles[key]
            roles[role] = roles.get(role, ()) + (index[name],) if role in CHAINS else (index[name],)
    return {r: roles[r] for r in ROLES if r in roles}


def _by_structure(parents: np.ndarray, rest: np.ndarray) -> dict:
    """Roles from the skeleton's shape: legs are the two lowest chains from the root, the
    spine leads to the highest point, the arms are the two chains reaching farthest to the
    sides from the spine. {} when the skeleton does not have that shape."""
    J = len(parents)
    children = [[] for _ in range(J)]
    for j in range(1, J):
        children[parents[j]].append(j)
    tips = rest[:, 1]
    leaves = [j for j in range(J) if not children[j]]
    if len(leaves) < 5:
        return {}

    def path(j):
        out = []
        while j >= 0:
            out.append(j)
            j = parents[j]
        return out[::-1]

    roles = {"pelvis": (0,)}
    by_height = sorted(leaves, key=lambda j: tips[j, 1])
    head_leaf = by_height[-1]
    spine_path = path(head_leaf)[1:]
    low = [j for j in by_height if tips[j, 1] < rest[0, 0, 1]]
    legs = {}
    for j in low:
        side = "left" if tips[j, 0] > rest[0, 0, 0] else "right"
        legs.setdefault(side, j)
    on_spine = set(spine_path)
    arms = {}
    for side, sign in (("left", 1.0), ("right", -1.0)):
        candidates = [j for j in leaves if j not in legs.values() and j != head_leaf
                      and sign * (tips[j, 0] - rest[0, 0, 0]) > 0]
        if candidates:
            arms[side] = max(candidates, key=lambda j: sign * tips[j, 0] + len(path(j)) * 1e-9)
    if len(legs) < 2 or len(arms) < 2:
        return {}
    for side, leaf in legs.items():
        chain = [j for j in path(leaf)[1:] if j not in on_spine]
        if len(chain) < 3:
            return {}
        lengths = np.linalg.norm(rest[chain, 1] - rest[chain, 0], axis=1)
        # thigh and shin: the longest consecutive pair of bones down the leg
        k = int(np.argmax(lengths[:-1] + lengths[1:]))
        for role, at in (("hip", k - 1), ("thigh", k), ("shin", k + 1), ("foot", k + 2), ("toes", k + 3)):
            if 0 <= at < len(chain):
                roles[f"{side}_{role}"] = (chain[at],)
    branch = None
    for side, leaf in arms.items():
        chain = path(leaf)[1:]
        split = max(i for i, j in enumerate(chain) if j in on_spine)
        branch = chain[split] if branch is None else branch
        chain = chain[split + 1:]
        if len(chain) < 3:
            return {}
        names = ("clavicle", "upper_arm", "forearm", "hand") if len(chain) >= 4 else ("upper_arm", "forearm", "hand")
        for role, j in zip(names, chain):
            roles[f"{side}_{role}"] = (j,)
    if branch is not None and branch in spine_path:
        at = spine_path.index(branch)
        roles["spine"] = tuple(spine_path[:at + 1])
        rest_of = spine_path[at + 1:]
        if rest_of:
            roles["head"] = (rest_of[-1],)
            if len(rest_of) > 1:
                roles["neck"] = tuple(rest_of[:-1])
    return roles


def read_joint_map(path: str | os.PathLike, names: tuple) -> dict:
    """A ``--joint-map`` file: JSON or TOML (by extension, else tried in turn), joint name -> role.

    Raises MocapskinError naming the file for unreadable content, an unknown joint or an unknown role.
    """
    import tomllib

    try:
        text = open(path, encoding="utf-8-sig").read()             # a BOM is dropped
    except (OSError, UnicodeDecodeError) as error:
        raise MocapskinError(f"{path}: cannot read the joint map ({getattr(error, 'strerror', None) or error})") \
            from None
    data = None
    for loader in ((json.loads, tomllib.loads) if not str(path).endswith(".toml") else (tomllib.loads, json.loads)):
        try:
            data = loader(text)
            break
        except (ValueError, tomllib.TOMLDecodeError):
            continue
    if not isinstance(data, dict):
        raise MocapskinError(f"{path}: expected a JSON or TOML table of joint name = role")
    wanted = {}
    for name, role in data.items():
        if name not in names:
            raise MocapskinError(f"{path}: the skeleton has no joint {name!r}")
        if not isinstance(role, str) or role not in ROLES:
            raise MocapskinError(f"{path}: {name!r}: unknown role {role!r} (expected one of {', '.join(ROLES)})")
        wanted[name] = role
    return wanted


def expand(words, names: tuple, roles: dict, what: str = "--rest") -> tuple:
    """Joint indices for names, roles and role groups (``hands``), in skeleton order.

    Raises MocapskinError for a word that is none of them.
    """
    chosen = set()
    for word in words:
        word = word.strip()
        if not word:
            continue
        if word in names:
            chosen.add(names.index(word))
        elif word in roles:
            chosen.update(roles[word])
        elif word in GROUPS or word in SIDE_ROLES:
            group = GROUPS.get(word, tuple(f"{s}_{word}" for s in SIDES))
            found = [j for r in group for j in roles.get(r, ())]
            if not found:
                raise MocapskinError(f"{what}: the skeleton has no joints with the role {word!r}")
            chosen.update(found)
        elif word in ROLES:
            raise MocapskinError(f"{what}: the skeleton has no joint with the role {word!r} (see --joint-map)")
        else:
            raise MocapskinError(f"{what}: unknown joint {word!r}: neither a joint of the skeleton nor a role "
                                 f"(a group: {', '.join(sorted(GROUPS))}; or a role such as left_forearm)")
    return tuple(sorted(chosen))
