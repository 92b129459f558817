# SPDX-License-Identifier: GPL-3.0-or-later
"""The spider's render mesh: a rigid exoskeleton of closed shells, each owned by one bone, in the rest pose.

Everything is in the skeleton's body frame (the armature's rest space, metres): +X right, +Y forward,
+Z up, origin on the ground under the cephalothorax centre. The mesh is made of closed, outward-facing
surfaces that may interpenetrate (a coxa starts inside the carapace, neighbouring leg bones overlap
in ball-like joints), so a leg can bend at any joint without opening a gap. Every vertex belongs to
exactly one bone with weight 1: an exoskeleton does not stretch.

Faces are stored the way ``bpy.types.Mesh`` stores them: a flat array of corner vertex indices
(``loops``) and the index of each face's first corner (``loop_start``); a face's corners run
counter-clockwise seen from outside. Faces are triangles (at the poles of each shell) and quads.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .mesh_shapes import Shell, bone_frame, cone, lathe, mottle, smoothstep, sphere, tube_profile
from .skeleton import Skeleton

MATERIAL_BODY = 0
MATERIAL_EYES = 1
"""Reserved for darker bands as separate faces; this mesh paints bands into :attr:`BodyMesh.shade` instead."""


@dataclass(frozen=True)
class BodyStyle:
    """Tunable proportions and resolution of the body mesh.

    Radii are in units of the leg span S (so the mesh scales with the skeleton); "proximal" is the end
    at the bone's head, "distal" at its tail.

    Attributes
    ----------
    leg_radii : 5 pairs (proximal, distal), in S
        Coxa, femur, patella, tibia, tarsus (the tarsus bone also stands for the metatarsus).
    palp_radii : 2 pairs (proximal, distal), in S
        ``palp`` and ``palp_tip``.
    chelicera_radius : float, in S
        Radius of a chelicera at its base; it tapers to ``chelicera_taper`` of that at its tail.
    chelicera_taper : float
        Distal radius of a chelicera as a share of its base radius.
    joint_bulge : float
        Extra radius at both ends of a leg bone, as a share of the radius (bulging joints).
    eye_radius : float
        Radius of the median eyes, in units of the cephalothorax half-length; laterals are a bit larger.
    leg_sides, leg_cap_rings : int
        Vertices around each leg tube; rings in each rounded end cap (poles excluded).
    body_sides, body_rings : int
        Segments around and rings (pole to pole) of the cephalothorax and abdomen shells.
    eye_sides, eye_rings : int
        Resolution of each eye sphere.
    insect_shade : float
        Darkness of an insect's cuticle (0 the lightest tan, 1 almost black).
    """

    # A huntsman's leg is about 1.5 % of its span thick at the femur (Heteropoda: 1.5-2 mm legs, 12 cm span).
    leg_radii: tuple[tuple[float, float], ...] = (
        (0.0098, 0.0090), (0.0088, 0.0073), (0.0075, 0.0066), (0.0064, 0.0051), (0.0046, 0.0020),
    )
    palp_radii: tuple[tuple[float, float], ...] = ((0.0075, 0.0068), (0.0066, 0.0045))
    chelicera_radius: float = 0.0088
    chelicera_taper: float = 0.6
    joint_bulge: float = 0.12
    eye_radius: float = 0.065
    leg_sides: int = 12
    leg_cap_rings: int = 2
    body_sides: int = 32
    body_rings: int = 16
    eye_sides: int = 12
    eye_rings: int = 6
    insect_shade: float = 0.9


BODY_STYLES: dict[str, BodyStyle] = {
    # Ant: slender legs, thin elbowed antennae, stout mandibles.
    "ant": BodyStyle(
        leg_radii=((0.0105, 0.0095), (0.0080, 0.0070), (0.0080, 0.0062), (0.0060, 0.0050), (0.0045, 0.0020)),
        palp_radii=((0.0045, 0.0040), (0.0040, 0.0028)), chelicera_radius=0.0090, chelicera_taper=0.45,
        joint_bulge=0.1),
    # Harvestman: hair-thin legs (about a third of a huntsman's), with small knobbed joints.
    "harvestman": BodyStyle(
        leg_radii=((0.0048, 0.0042), (0.0037, 0.0032), (0.0034, 0.0030), (0.0029, 0.0024), (0.0021, 0.0010)),
        palp_radii=((0.0045, 0.0040), (0.0040, 0.0030)), chelicera_radius=0.0050, joint_bulge=0.25,
        eye_radius=0.09, leg_sides=8),
}
"""Body styles of the species that are not built like the default (a huntsman)."""


@dataclass
class BodyMesh:
    """A polygon mesh skinned rigidly to the skeleton's bones.

    Attributes
    ----------
    vertices : (V, 3) float ndarray
        Rest positions in the armature's space, metres.
    loops : (L,) int ndarray
        Vertex index of every face corner; the corners of a face are counter-clockwise seen from outside.
    loop_start : (F,) int ndarray
        Index into ``loops`` of each face's first corner (faces are stored back to back).
    vertex_bone : (V,) int ndarray
        Index into ``skeleton.bones`` (and :attr:`bone_names`) of the one bone each vertex follows.
    face_material : (F,) int ndarray
        :data:`MATERIAL_BODY` (0) for the cuticle, :data:`MATERIAL_EYES` (1) for the eyes.
    shade : (V,) float ndarray
        Darkness of the cuticle colour in [0, 1] (0: the lightest tan, 1: almost black): mottling,
        leg bands, the abdomen's dorsal pattern. Meant for a per-vertex attribute read by the material.
    bone_names : tuple of str
        The names of ``skeleton.bones``, in order.
    """

    vertices: np.ndarray
    loops: np.ndarray
    loop_start: np.ndarray
    vertex_bone: np.ndarray
    face_material: np.ndarray
    shade: np.ndarray
    bone_names: tuple[str, ...] = field(default_factory=tuple)


class _Builder:
    """Accumulates closed shells, each owned by one bone with one material."""

    def __init__(self, bone_names: tuple[str, ...]):
        self.bone_names = bone_names
        self._verts: list[np.ndarray] = []
        self._loops: list[np.ndarray] = []
        self._starts: list[np.ndarray] = []
        self._bone: list[np.ndarray] = []
        self._mat: list[np.ndarray] = []
        self._shade: list[np.ndarray] = []
        self._n_verts = 0
        self._n_loops = 0

    def add(self, shell: tuple[np.ndarray, np.ndarray, np.ndarray], bone: str, material: int,
            shade: np.ndarray | float) -> None:
        verts, loops, starts = shell
        self._verts.append(verts)
        self._loops.append(loops + self._n_verts)
        self._starts.append(starts + self._n_loops)
        self._bone.append(np.full(len(verts), self.bone_names.index(bone)))
        self._mat.append(np.full(len(starts), material))
        self._shade.append(np.broadcast_to(np.asarray(shade, float), (len(verts),)).copy())
        self._n_verts += len(verts)
        self._n_loops += len(loops)

    def build(self) -> BodyMesh:
        return BodyMesh(
            vertices=np.concatenate(self._verts), loops=np.concatenate(self._loops).astype(np.int64),
            loop_start=np.concatenate(self._starts).astype(np.int64),
            vertex_bone=np.concatenate(self._bone).astype(np.int64),
            face_material=np.concatenate(self._mat).astype(np.int64),
            shade=np.clip(np.concatenate(self._shade), 0.0, 1.0), bone_names=self.bone_names,
        )
















def build_body_mesh(skeleton: Skeleton, style: BodyStyle | None = None) -> BodyMesh:
    """The render mesh of a huntsman-like spider for ``skeleton``, in its rest pose.

    Parameters
    ----------
    skeleton : Skeleton
        From :func:`~.skeleton.build_skeleton`; sizes follow ``skeleton.span`` and its body semi-axes.
    style : BodyStyle, optional
        Proportions and resolution; the defaults give about 10,000 vertices.

    Returns
    -------
    BodyMesh whose ``vertex_bone`` indexes ``skeleton.bones``.
    """
    style = style or BODY_STYLES.get(skeleton.species.name, BodyStyle())
    out = _Builder(tuple(b.name for b in skeleton.bones))
    bones = {b.name: b for b in skeleton.bones}
    shells = body_shells(skeleton)
    if skeleton.species.head_length > 0.0:
        _add_insect_body(out, skeleton, bones, shells, style)
    else:
        carapace = _add_cephalothorax(out, skeleton, shells["carapace"][0], style)
        _add_eyes(out, carapace, skeleton, style)
        _add_abdomen(out, skeleton, bones["abdomen"], shells["belly"][0], style)
        _add_mouthparts(out, skeleton, bones, style)
    _add_legs(out, skeleton, bones, style)
    return out.build()


def _add_insect_body(out: _Builder, skeleton: Skeleton, bones: dict, shells: dict, style: BodyStyle) -> None:
    """An insect (an ant): a narrow humped thorax, a head with compound eyes, mandibles and elbowed
    antennae, a node-shaped waist and a round gaster; dark, glossy and faintly mottled."""
    feature = _feature_size(skeleton)
    a, b, c = skeleton.cephalothorax
    h = skeleton.body_height

    def add(shell, bone, base):
        verts, loops, starts = shell.mesh(style.body_sides, style.body_rings)
        out.add((verts, loops, starts), bone, MATERIAL_BODY, base + 0.08 * mottle(verts, feature))

    add(shells["thorax"][0], "thorax", style.insect_shade)
    head = bones["head"]
    hl = float(np.linalg.norm(head.tail - head.head))
    centre = 0.5 * (head.head + head.tail)
    add(shells["head"][0], "head", style.insect_shade)
    for sign in (-1.0, 1.0):  # compound eyes on the head's sides
        eye = centre + np.array([sign * 0.42 * hl, 0.12 * hl, 0.1 * hl])
        out.add(sphere(eye, 0.13 * hl, style.eye_sides, style.eye_rings, np.array([sign, 0.0, 0.0])), "head",
                MATERIAL_EYES, 1.0)
    waist = skeleton.pedicel_y + 0.5 * (-a - skeleton.pedicel_y)
    out.add(sphere(np.array([0.0, waist, h + 0.1 * c]), 0.45 * c, style.eye_sides, style.eye_rings,
                   np.array([0.0, 0.0, 1.0])), "abdomen", MATERIAL_BODY, style.insect_shade)
    add(shells["gaster"][0], "abdomen", style.insect_shade)
    S = skeleton.span
    for side in ("L", "R"):
        jaw = bones[f"chelicera.{side}"]
        shell, _ = _tube(jaw.head, jaw.tail, jaw.z_axis, style.chelicera_radius * S,
                         style.chelicera_taper * style.chelicera_radius * S, style, tip_inside=True)
        out.add(shell, jaw.name, MATERIAL_BODY, style.insect_shade)
        for name, (r0, r1), tip in ((f"palp.{side}", style.palp_radii[0], False),
                                    (f"palp_tip.{side}", style.palp_radii[1], True)):
            bone = bones[name]
            shell, _ = _tube(bone.head, bone.tail, bone.z_axis, r0 * S, r1 * S, style, tip_inside=tip)
            out.add(shell, name, MATERIAL_BODY, style.insect_shade)


def body_shells(skeleton: Skeleton) -> dict[str, tuple[Shell, str]]:
    """The closed shells of the body proper (not the legs, eyes or mouthparts), rest body frame, metres.

    Returns ``{part: (shell, bone)}``: for a spider ``"carapace"`` and ``"belly"`` (the abdomen); for an insect
    ``"thorax"``, ``"head"`` and ``"gaster"``. The render mesh is built from these, and the leg IK keeps the
    legs out of them (:mod:`.body_clearance`), so both see the same body. Empty for an adopted rig (its body is
    the user's mesh).
    """
    if skeleton.species.name == "adopted":
        return {}
    a, b, c = skeleton.cephalothorax
    h = skeleton.body_height
    bones = {bone.name: bone for bone in skeleton.bones}
    a_ab, b_ab, c_ab = skeleton.abdomen
    tail = bones["abdomen"].tail
    if skeleton.species.head_length > 0.0:
        head = bones["head"]
        hl = float(np.linalg.norm(head.tail - head.head))
        return {
            "thorax": (Shell(np.array([0.0, 0.0, h]), a, b, 1.1 * c, 0.8 * c, front_blunt=0.2, rear_blunt=0.3,
                             width_slope=0.15), "thorax"),
            "head": (Shell(0.5 * (head.head + head.tail), 0.55 * hl, 0.45 * hl, 0.38 * hl, 0.32 * hl,
                           front_blunt=0.3, rear_blunt=0.5, width_slope=0.1), "head"),
            "gaster": (Shell(tail + np.array([0.0, a_ab, 0.0]), a_ab, b_ab, c_ab, 0.9 * c_ab, front_blunt=0.25,
                             rear_blunt=0.1, width_slope=-0.05), "abdomen"),
        }
    a_mesh = 1.04 * a_ab  # tucked a little under the carapace
    return {
        "carapace": (Shell(np.array([0.0, 0.0, h]), a, b, 0.85 * c, 0.75 * c, front_blunt=0.35, rear_blunt=0.1,
                           width_slope=-0.04), "thorax"),
        "belly": (Shell(tail + np.array([0.0, a_mesh, 0.0]), a_mesh, b_ab, 0.8 * c_ab, 0.85 * c_ab,
                        front_blunt=0.05, rear_blunt=0.05, width_slope=-0.06), "abdomen"),
    }


def _feature_size(skeleton: Skeleton) -> float:
    """Size of the mottling blotches, metres."""
    return 0.02 * skeleton.span


def _add_cephalothorax(out: _Builder, skeleton: Skeleton, carapace: Shell, style: BodyStyle) -> Shell:
    """Low and round, blunt in front where the eyes sit, flatter underneath (the sternum)."""
    a, b, c = skeleton.cephalothorax
    verts, loops, starts = carapace.mesh(style.body_sides, style.body_rings)
    rel = verts - carapace.center
    u, fx, fz = rel[:, 1] / a, rel[:, 0] / b, rel[:, 2] / c
    # Dark striae radiating from the fovea, a paler margin and sternum.
    fy = u + 0.25
    angle, dist = np.arctan2(fx, fy), np.hypot(fx, fy)
    striae = 0.25 * np.clip(np.cos(8 * angle), 0, 1) ** 2 * smoothstep(0.15, 0.35, dist) * (fz > 0)
    fovea = 0.35 * np.exp(-((fx / 0.06) ** 2 + (fy / 0.14) ** 2))
    margin = -0.2 * smoothstep(0.55, 0.8, np.hypot(fx, u)) * smoothstep(-0.2, 0.4, fz)
    shade = 0.36 + striae + fovea + margin + 0.12 * mottle(verts, _feature_size(skeleton)) - 0.15 * (fz < -0.2)
    out.add((verts, loops, starts), "thorax", MATERIAL_BODY, shade)
    return carapace


#: The eyes on the front of the carapace, one side: (lateral x / half-width, height z / half-height, size).
#: Anterior row (median, lateral), then the posterior row, both nearly straight as in huntsman spiders.
_EYES: tuple[tuple[float, float, float], ...] = (
    (0.11, 0.30, 1.0), (0.30, 0.36, 1.12), (0.13, 0.68, 0.95), (0.36, 0.66, 1.12),
)


def _add_eyes(out: _Builder, carapace: Shell, skeleton: Skeleton, style: BodyStyle) -> None:
    """Eight glossy spheres, a third sunk into the carapace (bone "thorax": the eyes sit on the carapace)."""
    r_eye = style.eye_radius * skeleton.cephalothorax[0]
    for ex, ez, size in _EYES:
        for sign in (-1.0, 1.0):
            # Seen from the front, the eye sits at this normalised ring radius and angle.
            rho, theta = float(np.hypot(ex, ez)), float(np.arctan2(ez, sign * ex))
            p, n = carapace.point(carapace.front_psi(rho), theta)
            r = r_eye * size
            out.add(sphere(p - 0.3 * r * n, r, style.eye_sides, style.eye_rings, n), "thorax", MATERIAL_EYES, 1.0)


def _add_abdomen(out: _Builder, skeleton: Skeleton, bone, belly: Shell, style: BodyStyle) -> None:
    """An oval from the pedicel back to the bone's tail, tucked a little under the carapace; spinnerets."""
    a, b, c = skeleton.abdomen
    a_mesh, center = belly.a, belly.center
    verts, loops, starts = belly.mesh(style.body_sides, style.body_rings)
    rel = verts - center
    u, fx, fz = rel[:, 1] / a_mesh, rel[:, 0] / b, rel[:, 2] / c
    # The dorsal folium: a dark median band with chevrons, a paler heart mark, a pale belly.
    half_width = 0.28 + 0.08 * np.cos(7.0 * np.pi * (u + 1.0) / 2.0) * smoothstep(-0.9, 0.2, -u) - 0.1 * u
    folium = 0.4 * smoothstep(0.06, -0.04, np.abs(fx) - half_width) * smoothstep(0.1, 0.5, fz)
    heart = 0.15 * smoothstep(0.06, 0.0, np.abs(fx) - 0.07) * (u > 0.1) * (fz > 0.3)
    belly_shade = -0.2 * smoothstep(0.0, -0.5, fz)
    shade = 0.32 + folium - heart + belly_shade + 0.15 * mottle(verts, _feature_size(skeleton))
    out.add((verts, loops, starts), bone.name, MATERIAL_BODY, shade)
    # Spinnerets: two short cones under the rear tip, ending at the bone's tail.
    for sign in (-1.0, 1.0):
        base = bone.tail + np.array([sign * 0.12 * b, 0.28 * a, -0.3 * c])
        tip = base + np.array([sign * 0.04 * a, -0.26 * a, -0.03 * c])
        shell, _ = _tube(base, tip, np.array([0.0, 0.0, 1.0]), 0.09 * b, 0.05 * b, style, tip_inside=True)
        out.add(shell, bone.name, MATERIAL_BODY, 0.5)


def _add_mouthparts(out: _Builder, skeleton: Skeleton, bones: dict, style: BodyStyle) -> None:
    """Stout chelicerae rooted inside the carapace front, each with a fang folded inward; two-bone palps."""
    S = skeleton.span
    feature = _feature_size(skeleton)
    r_ch = style.chelicera_radius * S
    for side, sign in (("L", -1.0), ("R", 1.0)):
        bone = bones[f"chelicera.{side}"]
        axis = (bone.tail - bone.head) / np.linalg.norm(bone.tail - bone.head)
        shell, _ = _tube(bone.head - 1.6 * r_ch * axis, bone.tail, bone.z_axis, r_ch,
                         style.chelicera_taper * r_ch, style)
        out.add(shell, bone.name, MATERIAL_BODY, 0.7 + 0.1 * mottle(shell[0], feature))
        fang_dir = np.array([-sign * 0.8, -0.35, -0.5])
        fang_tip = bone.tail + 1.3 * r_ch * fang_dir / np.linalg.norm(fang_dir)
        shell, _ = _tube(bone.tail, fang_tip, bone.z_axis, 0.32 * r_ch, 0.08 * r_ch, style, tip_inside=True)
        out.add(shell, bone.name, MATERIAL_BODY, 1.0)

        for name, (r0, r1), tip in ((f"palp.{side}", style.palp_radii[0], False),
                                    (f"palp_tip.{side}", style.palp_radii[1], True)):
            palp = bones[name]
            shell, _ = _tube(palp.head, palp.tail, palp.z_axis, r0 * S, r1 * S, style, tip_inside=tip)
            out.add(shell, name, MATERIAL_BODY, 0.45 + 0.1 * mottle(shell[0], feature))


def _add_legs(out: _Builder, skeleton: Skeleton, bones: dict, style: BodyStyle) -> None:
    """Tapered spiny tubes, thicker on the longer legs, with dark bands before the knees and dark feet (an
    insect's: smooth and dark)."""
    reach = skeleton.reach
    thickness = leg_thickness(reach)
    feature = _feature_size(skeleton)
    segment_names = skeleton.segment_names
    insect = skeleton.species.head_length > 0.0
    for leg, leg_name in enumerate(skeleton.legs.names):
        for seg, seg_name in enumerate(segment_names):
            bone = bones[f"{leg_name}.{seg_name}"]
            r0, r1 = (r * skeleton.span * thickness[leg] for r in style.leg_radii[seg])
            is_tip = seg == len(segment_names) - 1
            shell, t = _tube(bone.head, bone.tail, bone.z_axis, r0, r1, style, tip_inside=is_tip)
            if insect:  # an insect's legs: as dark as its body, smooth and without spines
                out.add(shell, bone.name, MATERIAL_BODY, style.insect_shade + 0.05 * mottle(shell[0], feature))
                continue
            shade = 0.36 + 0.15 * mottle(shell[0], feature)
            if seg_name in ("femur", "tibia"):
                shade = shade + 0.28 * np.exp(-((t - 0.78) / 0.08) ** 2)
            if seg_name == "patella":
                shade = shade + 0.12
            if is_tip:
                shade = shade + 0.45 * smoothstep(0.55, 0.95, t)
            out.add(shell, bone.name, MATERIAL_BODY, shade)
            for spine in _spines(bone, _SPINES.get(seg_name, ()), r0, r1):
                out.add(spine, bone.name, MATERIAL_BODY, 0.85)


#: Spines per leg bone: (position along the bone 0..1, angle around it from dorsal toward +X, radians).
_SPINES: dict[str, tuple[tuple[float, float], ...]] = {
    "femur": ((0.3, 0.0), (0.55, 0.0), (0.8, 0.0), (0.65, 1.2), (0.65, -1.2)),
    "patella": ((0.5, 0.0),),
    "tibia": ((0.25, 2.4), (0.25, -2.4), (0.6, 2.4), (0.6, -2.4), (0.4, 1.3), (0.4, -1.3), (0.7, 0.0)),
    "tarsus": ((0.15, 2.4), (0.15, -2.4), (0.4, 2.4), (0.4, -2.4)),
}


def _spines(bone, layout: tuple[tuple[float, float], ...], r0: float, r1: float):
    """Short cones standing out of a leg bone of radius ``r0``..``r1`` and leaning 55 degrees distally."""
    x, y, z = bone_frame(bone.head, bone.tail, np.asarray(bone.z_axis, float)).T
    length = float(np.linalg.norm(bone.tail - bone.head))
    lean = np.radians(55.0)
    for t, angle in layout:
        radius = r0 + (r1 - r0) * t
        radial = np.cos(angle) * z + np.sin(angle) * x
        base = bone.head + t * length * y + 0.7 * radius * radial
        tip = base + 1.6 * radius * (radial * np.cos(lean) + y * np.sin(lean))
        yield cone(base, tip, radial, 0.16 * radius, sides=5)




def _tube(head: np.ndarray, tail: np.ndarray, z_axis: np.ndarray, r0: float, r1: float, style: BodyStyle,
          tip_inside: bool = False):
    """A closed tapered tube from ``head`` to ``tail`` (3,), its cross-section oriented by the bone frame.

    Returns the shell ``(vertices, loops, loop_start)`` and each vertex's position along the bone, (V,) in [0, 1].
    """
    frame = bone_frame(head, tail, np.asarray(z_axis, float))
    length = float(np.linalg.norm(tail - head))
    s, r, t = tube_profile(length, r0, r1, style.leg_cap_rings, style.joint_bulge, tip_inside)
    shell = lathe(head, frame, s, r, r, r, style.leg_sides)
    return shell, np.concatenate([[t[0]], np.repeat(t[1:-1], style.leg_sides), [t[-1]]])


def style_tube_radii(style: BodyStyle, n_bones: int | None = None) -> np.ndarray:
    """(B,) the largest ring radius of each leg bone's tube in spans S, for a leg of average thickness: the
    bulged proximal joint of the tube :func:`_add_legs` builds (``mesh_shapes.tube_profile``; it does not depend
    on the bone's length). Resampled to ``n_bones`` when the style has another number of bones."""
    radii = []
    for seg, (r0, r1) in enumerate(style.leg_radii):
        _s, r, _t = tube_profile(1.0, r0, r1, style.leg_cap_rings, style.joint_bulge,
                                 tip_inside=seg == len(style.leg_radii) - 1)
        radii.append(float(r.max()))
    radii = np.array(radii)
    if n_bones is not None and n_bones != len(radii):
        radii = np.interp(np.linspace(0.0, len(radii) - 1.0, n_bones), np.arange(len(radii)), radii)
    return radii


def leg_thickness(reach: np.ndarray) -> np.ndarray:
    """(L,) the mesh's leg thickness factor for legs of ``reach`` (L,) (any unit): thicker on longer legs."""
    return np.sqrt(reach / reach.mean())


def leg_tube_radii(skeleton: Skeleton, style: BodyStyle | None = None) -> np.ndarray:
    """(L, B) radius of each leg bone's tube in the render mesh, in spans S: the largest ring radius of the tube
    :func:`_add_legs` builds (the bulged proximal joint, thicker on longer legs), so a capsule of this radius
    round the bone's centre line encloses the tube. ``style`` defaults to the species' body style, as in
    :func:`build_body_mesh`; a rig that is not a generated species gets the default style's."""
    style = style or BODY_STYLES.get(skeleton.species.name, BodyStyle())
    n_bones = skeleton.lengths.shape[1]
    return leg_thickness(skeleton.reach)[:, None] * style_tube_radii(style, n_bones)[None, :]
