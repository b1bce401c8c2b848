"""The PRT shader-header language: a shader's ``/*PRT ... */`` block parsed into PRT materials.

First stage of the pipeline (configuration). As in ATI's Sushi engine, PRT is enabled and
configured in the shader: its header block lists PRT *materials*, each a receiver (gets transfer
coefficients) or a blocker (only casts shadows), and each numbered so that one shader can take
part in several simulations (e.g. indoor and outdoor blocker groups, or several bind frames).

Shader file format
------------------
A shader is a text file (``.fx`` in ``scenes/``). Its PRT header is a block comment that opens
with ``/*PRT`` alone on its line (leading and trailing blanks allowed; ``/*PRT`` followed by text
on the same line is an error) and ends at the next ``*/``. A shader has at most one such block;
a shader without one has no PRT materials. Inside the block::

    /*PRT
    // indoor and outdoor transfer
    PrtReceiver0 SHOrder(6) Rays(2048) DiffuseCoef(cBase)
    Prt Receiver 1 SHOrder(6)
                   DiffuseCoef("tBase") WSNormals("tBump")
    */

* A material starts at a word beginning with ``Prt``: the compact form ``PrtReceiver0`` /
  ``PrtBlocker1`` or the long form ``Prt Receiver 0`` (``Prt [TYPE] [INDEX]``). Its options follow
  until the next material or the end of the block, so they may span several lines; ``//``
  comments and blank lines are allowed anywhere, free text is not.
* TYPE is ``Receiver`` or ``Blocker``; INDEX an integer ``0 .. MAX_PRT_MATERIALS - 1`` (0..15),
  unique within the header whatever the type.
* An option is ``Name(arg, ...)``. Arguments are numbers (``6``, ``-0.5``, ``1.19``, ``2e-3``),
  double-quoted strings without escapes (``"tBase"``), or identifiers (``VertexColor``, an artist
  variable). An RGB option takes three numbers, or one number meaning grey (r = g = b); the three
  may also be wrapped in their own parentheses: ``DiffuseCoef((1, 1, 1))``.
* Option and type names match case-insensitively; results use the canonical names below.
  Artist-variable names are case-sensitive, as in HLSL.

Artist variables are globals of the shader outside the header, with a literal initialiser::

    uniform float3 cBase : DIFFUSE < string UIWidget = "Color"; > = {0.8, 0.6, 0.4};
    static const float fGrey = 0.5f;

The qualifiers ``uniform static const extern shared volatile``, one ``: SEMANTIC`` and one
``<annotation>`` block are tolerated; numbers may carry an HLSL ``f``/``h`` suffix. ``float3`` takes
``{r, g, b}``, ``float3(r, g, b)`` or one number (grey); ``float`` takes ``v``, ``{v}`` or
``float(v)``. A braced or constructor initialiser of the wrong shape (``float3 c = {1, 2};``) is
a :class:`~sushi_prt.base.errors.HeaderError`; a global initialised by an expression
(``1.0 / 3.0``) is not an artist variable and is skipped. Declarations inside braces or
parentheses (function bodies and parameters) are not globals.

For API convenience :func:`parse_shader_text` also takes a bare header: a text without a
``/*PRT`` marker whose first token starts with ``Prt`` is read as the block's contents.

Options
-------
=================  ===========================================  ===========  =================
Option             Value                                         Default      Field
=================  ===========================================  ===========  =================
SHOrder            integer 1..30 (order n: n*n coefficients)     3            ``sh_order``
Rays               integer >= 1, rays per sample                 1024         ``rays``
Bounces            integer >= 1 (the direct pass is bounce 1)    1            ``bounces``
SSS                0 or 1, subsurface scattering                 0            ``sss``
Spectral           0 or 1, per-channel transfer                  0            ``spectral``
HighQualityCPCA    0 or 1, iterative CPCA (Sloan et al. 2003)    unset (0)    ``high_quality_cpca``
PCAWeightVectors   integer >= 1, 4 weights each; turns CPCA on   unset (off)  ``pca_weight_vectors``
PCAClusters        integer >= 1                                  unset (1)    ``pca_clusters``
Dilation           integer >= 0, texels                          unset        ``dilation``
TexTargets         one or more strings                           () (vertex)  ``tex_targets``
DiffuseCoef        RGB >= 0, variable, ``VertexColor``, string   (1, 1, 1)    ``diffuse_coef``
WSNormals          string, world-space normal map                unset        ``ws_normals``
Refraction         number > 0, index of refraction               1.3          ``refraction``
ScatteringCoef     RGB >= 0, reduced scattering                  unset        ``scattering_coef``
AbsorptionCoef     RGB >= 0                                      unset        ``absorption_coef``
SSSMaterial        a measured material by name, e.g. ``marble``  unset        ``sss_material``
SSSModel           ``dipole``, ``tabulated``, ``walk``, ``auto``  ``dipole``   ``sss_model``
BindFrame          integer >= 0 or string                        unset        ``bind_frame``
AdaptiveRays       0 or 1, rays per sample from its own variance 0            ``adaptive_rays``
=================  ===========================================  ===========  =================

``AdaptiveRays(1)`` (opt-in) chooses each sample's rays from the estimated variance of its
own transfer estimate after a pilot of 64 rays, and ``Rays(n)`` becomes the *cap*: a sample
traces between n/4 and n rays besides its pilot (the mean depends on the scene). It needs
``Rays`` >= 256 and, for now, ``Bounces(1)``; the estimator, its rule and what it gains
(measured: nothing on the default scene's statue, whose samples' errors are too alike) are
in :class:`mitsuba_plugins.prt_transfer.PrtTransferIntegrator` ("Adaptive sampling").

Aliases: ``TextureTargets`` and ``TextureTarget`` for ``TexTargets``, ``AbsorbtionCoef`` (the
talk's spelling) for ``AbsorptionCoef``. A blocker takes only ``BindFrame`` and ``DiffuseCoef``
(its reflectance, which interreflection bounces of its index gather; default white). Refraction,
ScatteringCoef, AbsorptionCoef, SSSMaterial and SSSModel are only used with ``SSS(1)``.

Subsurface coefficients are per millimetre (the scene declares its length scale,
``mm_per_unit``). ``SSSMaterial(name)`` (quoted or bare, case-insensitive) takes σs', σa and η
from Jensen et al.'s measured table (:data:`sushi_prt.base.materials.MATERIALS`: apple, chicken1,
chicken2, cream, ketchup, marble, potato, skimmilk, skin1, skin2, spectralon, wholemilk);
ScatteringCoef, AbsorptionCoef and Refraction given beside it override its values. An
``SSS(1)`` receiver with neither (and no ``sss_material`` in the scene file) is an error at bake
time, located at the material.

``SSSModel(name)`` (quoted or bare, case-insensitive) chooses how an ``SSS(1)`` receiver's light
travels through its medium (:data:`SSS_MODELS`): ``dipole`` (the default, D3DX's: Jensen et al.
2001's dipole summed over the receiver's own samples), ``tabulated`` (a Monte Carlo profile of
the semi-infinite medium with the same boundary, accurate for thick objects, summed the same
way; its tables are computed at bake time, seconds per channel, and cached on disk:
:mod:`sushi_prt.sss.tabulated`), ``walk``
(volumetric random walks inside the receiver's closed mesh, as Mitsuba's ``volpath`` follows
light: right for small and thin objects, and the most expensive; ``Rays(n)`` is then the walks
per sample per colour channel, :mod:`sushi_prt.sss.walk`) and ``auto`` (walks where the object
is thin against its diffusion length, the thick-object profile where it is thick:
:func:`sushi_prt.sss.walk.choose_model` states the criterion, the bake logs the choice per
object).

Errors are :class:`~sushi_prt.base.errors.HeaderError` located by file, line and column (both
from 1, counted in the whole file; a tab is one column), with ``field`` the canonical option
name where there is one and ``suggestion`` the nearest valid name for a misspelt option or type.

Public names: :func:`parse_shader_file`, :func:`parse_shader_text`, :class:`ShaderHeader`,
:class:`PrtMaterial`, :class:`DiffuseSource`, :func:`unsupported_features`,
:func:`ignored_options`, :func:`check_supported`, :func:`format_option`, :func:`option_values`,
:data:`OPTION_NAMES`,
:data:`OPTION_ALIASES`, :data:`MAX_PRT_MATERIALS`, :data:`SSS_MODELS`.

Reference: C. Oat, "Adding Spherical Harmonic Lighting to the Sushi Engine", ATI Research
(``shared/seed/sushi-prt-talk.md``).
"""

from __future__ import annotations

import bisect
import dataclasses
import difflib
import math
import os
import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Literal

from ..base.errors import HeaderError, NotSupportedYetError

__all__ = [
    "MAX_PRT_MATERIALS",
    "SSS_MODELS",
    "OPTION_ALIASES",
    "OPTION_NAMES",
    "DiffuseSource",
    "PrtMaterial",
    "ShaderHeader",
    "check_supported",
    "format_option",
    "ignored_options",
    "option_values",
    "parse_shader_file",
    "parse_shader_text",
    "unsupported_features",
]

MAX_PRT_MATERIALS = 16  # material indices are 0 .. MAX_PRT_MATERIALS - 1
SSS_MODELS = ("dipole", "tabulated", "walk", "auto")  # SSSModel(name); module docstring

RGB = tuple[float, float, float]
DiffuseKind = Literal["literal", "variable", "vertex_color", "texture"]
MaterialKind = Literal["receiver", "blocker"]


@dataclass(frozen=True)
class DiffuseSource:
    """Where a receiver's diffuse reflectance comes from (the ``DiffuseCoef`` option).

    ``kind`` is ``"literal"`` (``value`` set), ``"variable"`` (``name`` of an artist variable and
    its ``value`` as declared in the shader; a scene may override it with :meth:`with_value`),
    ``"vertex_color"`` (neither) or ``"texture"`` (``name`` of the albedo map).
    """

    kind: DiffuseKind
    value: RGB | None = None
    name: str | None = None

    @classmethod
    def literal(cls, rgb: float | Sequence[float]) -> DiffuseSource:
        return cls("literal", _as_rgb(rgb, "rgb"))

    @classmethod
    def variable(cls, name: str, rgb: float | Sequence[float]) -> DiffuseSource:
        return cls("variable", _as_rgb(rgb, "rgb"), name)

    @classmethod
    def vertex_color(cls) -> DiffuseSource:
        return cls("vertex_color")

    @classmethod
    def texture(cls, name: str) -> DiffuseSource:
        return cls("texture", None, name)

    def with_value(self, rgb: float | Sequence[float]) -> DiffuseSource:
        """This source with its constant colour replaced (literal and variable sources only)."""
        if self.kind not in ("literal", "variable"):
            raise ValueError(f"DiffuseCoef: a {self.kind} source has no constant value to set")
        return dataclasses.replace(self, value=_as_rgb(rgb, "rgb"))

    def header_text(self) -> str:
        """The ``DiffuseCoef`` argument text, e.g. ``0.5, 0.5, 0.5``, ``cBase`` or ``"tBase"``."""
        if self.kind == "literal":
            return _format_numbers(self.value)
        if self.kind == "variable":
            return self.name
        if self.kind == "vertex_color":
            return "VertexColor"
        return _quote(self.name)


WHITE_DIFFUSE = DiffuseSource("literal", (1.0, 1.0, 1.0))


@dataclass(frozen=True)
class PrtMaterial:
    """One PRT material of a shader header: a receiver or blocker of one simulation index.

    Fields map one to one onto the header options (see the module's option table for values and
    defaults); options a blocker does not take keep their defaults. ``explicit`` holds the
    canonical names of the options the header gave. ``line`` and ``file`` locate the material's
    ``Prt`` word and take no part in equality.
    """

    index: int
    kind: MaterialKind
    sh_order: int = 3
    rays: int = 1024
    bounces: int = 1
    sss: bool = False
    spectral: bool = False
    high_quality_cpca: bool | None = None
    pca_weight_vectors: int | None = None
    pca_clusters: int | None = None
    dilation: int | None = None
    tex_targets: tuple[str, ...] = ()
    diffuse_coef: DiffuseSource = WHITE_DIFFUSE
    ws_normals: str | None = None
    refraction: float = 1.3
    scattering_coef: RGB | None = None
    absorption_coef: RGB | None = None
    sss_material: str | None = None
    bind_frame: int | str | None = None
    adaptive_rays: bool = False
    sss_model: str = "dipole"
    explicit: frozenset[str] = frozenset()
    line: int = field(default=0, compare=False)
    file: str = field(default="<string>", compare=False)

    @property
    def is_receiver(self) -> bool:
        return self.kind == "receiver"

    @property
    def is_blocker(self) -> bool:
        return self.kind == "blocker"

    @property
    def name(self) -> str:
        """The compact header name, e.g. ``PrtReceiver0``."""
        return f"Prt{self.kind.capitalize()}{self.index}"

    def header_text(self) -> str:
        """This material as one canonical header line, with its explicit options only."""
        options = [format_option(self, o.name) for o in _OPTIONS if o.name in self.explicit]
        return " ".join([self.name, *options])


@dataclass(frozen=True)
class ShaderHeader:
    """The PRT materials of one shader, in header order, and its artist variables.

    ``variables`` maps each artist variable to its declared value: 3 numbers for a ``float3``,
    1 for a ``float``.
    """

    file: str
    materials: tuple[PrtMaterial, ...] = ()
    variables: dict[str, tuple[float, ...]] = field(default_factory=dict, hash=False)

    def __iter__(self) -> Iterator[PrtMaterial]:
        return iter(self.materials)

    def __len__(self) -> int:
        return len(self.materials)

    def indices(self) -> tuple[int, ...]:
        """The material indices used, ascending."""
        return tuple(sorted(m.index for m in self.materials))

    @property
    def receivers(self) -> tuple[PrtMaterial, ...]:
        return tuple(m for m in self.materials if m.is_receiver)

    @property
    def blockers(self) -> tuple[PrtMaterial, ...]:
        return tuple(m for m in self.materials if m.is_blocker)

    def material(self, index: int) -> PrtMaterial:
        """The material of ``index``; ``KeyError`` if the header has none."""
        for material in self.materials:
            if material.index == index:
                return material
        raise KeyError(f"{self.file}: no PRT material of index {index} (has {self.indices()})")

    def receiver(self, index: int) -> PrtMaterial:
        """The receiver of ``index``; ``KeyError`` if there is none (or it is a blocker)."""
        return self._of_kind(index, "receiver")

    def blocker(self, index: int) -> PrtMaterial:
        """The blocker of ``index``; ``KeyError`` if there is none (or it is a receiver)."""
        return self._of_kind(index, "blocker")

    def _of_kind(self, index: int, kind: MaterialKind) -> PrtMaterial:
        material = self.material(index)
        if material.kind != kind:
            raise KeyError(f"{self.file}: PRT material {index} is a {material.kind}, not a {kind}")
        return material


def parse_shader_file(path: str | os.PathLike[str]) -> ShaderHeader:
    """Parse the PRT header and artist variables of the shader file at ``path``."""
    file = os.fspath(path)
    try:
        with open(file, encoding="utf-8-sig") as stream:
            text = stream.read()
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise HeaderError(f"cannot read the shader: {reason}", file=file) from exc
    return parse_shader_text(text, file=file)


def parse_shader_text(text: str, file: str = "<string>") -> ShaderHeader:
    """Parse a shader's text, or a bare header text (see the module docstring).

    ``file`` names the text in errors and in the materials.
    """
    locator = _Locator(text, file)
    if _BARE_HEADER.match(text) and "/*PRT" not in text:
        block, variables = (0, len(text)), {}
    else:
        code, block = _scan_source(text, locator)
        variables = _artist_variables(code, locator)
    if block is None:
        return ShaderHeader(file, (), variables)
    tokens = _tokenize(text, block[0], block[1], locator)
    materials = _HeaderParser(tokens, locator, variables).parse()
    return ShaderHeader(file, materials, variables)


def format_option(material: PrtMaterial, name: str) -> str:
    """Option ``name`` (canonical or alias) of ``material`` as header text, e.g. ``Rays(64)``."""
    option = _OPTION_BY_NAME[name.lower()]
    value = getattr(material, option.field)
    if isinstance(value, DiffuseSource):
        text = value.header_text()
    elif isinstance(value, bool):
        text = str(int(value))
    elif isinstance(value, str):
        text = _quote(value)
    elif isinstance(value, tuple) and all(isinstance(v, str) for v in value):
        text = ", ".join(_quote(v) for v in value)
    elif isinstance(value, tuple):
        text = _format_numbers(value)
    else:
        text = repr(value)
    return f"{option.name}({text})"


def option_values(material: PrtMaterial) -> dict[str, object]:
    """Every option of ``material`` by canonical name with its effective value, defaults
    included, as JSON values (numbers, booleans, strings, lists, ``None``; ``DiffuseCoef`` as its
    header text, e.g. ``cBase``: the value a variable resolves to is the caller's to add). Made
    from the option table, so an option added to the language is in it at once."""
    values: dict[str, object] = {}
    for option in _OPTIONS:
        value = getattr(material, option.field)
        if isinstance(value, DiffuseSource):
            value = value.header_text()
        elif isinstance(value, tuple):
            value = list(value)
        values[option.name] = value
    return values


@dataclass(frozen=True)
class _Unsupported:
    option: str  # canonical name
    reason: str
    applies: Callable[[PrtMaterial], bool] | None = None  # None: whenever the option is given


# What the baker parses but does not implement yet. Delete a row when its feature lands.
_NOT_SUPPORTED_YET: tuple[_Unsupported, ...] = (
    _Unsupported(
        "AdaptiveRays",
        "adaptive sampling covers the direct pass only, not Bounces(n > 1) yet",
        lambda m: m.adaptive_rays and m.bounces > 1,
    ),
    _Unsupported(
        "AdaptiveRays",
        "adaptive sampling covers the visibility direct pass, not random walks (SSSModel(walk) "
        "or auto) yet",
        lambda m: m.adaptive_rays and m.sss and m.sss_model in ("walk", "auto"),
    ),
)

# Options that only subsurface scattering reads.
_SSS_ONLY = ("Refraction", "ScatteringCoef", "AbsorptionCoef", "SSSMaterial", "SSSModel")


def unsupported_features(material: PrtMaterial) -> list[str]:
    """Why ``material`` cannot be baked yet: one reason per parsed but unimplemented option."""
    return [
        f"{format_option(material, row.option)}: {row.reason}"
        for row in _NOT_SUPPORTED_YET
        if (row.applies(material) if row.applies else row.option in material.explicit)
    ]


def ignored_options(material: PrtMaterial) -> list[str]:
    """Options ``material`` gives that have no effect: SSS-only options with ``SSS(0)``,
    ``Dilation`` without ``TexTargets``, ``HighQualityCPCA`` without ``PCAWeightVectors``."""
    notes = []
    if not material.sss:
        notes += [
            f"{format_option(material, name)}: has no effect without SSS(1)"
            for name in _SSS_ONLY
            if name in material.explicit
        ]
    if "Dilation" in material.explicit and not material.tex_targets:
        notes.append(f"{format_option(material, 'Dilation')}: has no effect without TexTargets")
    if "HighQualityCPCA" in material.explicit and material.pca_weight_vectors is None:
        notes.append(
            f"{format_option(material, 'HighQualityCPCA')}: has no effect without "
            "PCAWeightVectors (CPCA is off)"
        )
    return notes


def check_supported(material: PrtMaterial) -> None:
    """Raise :class:`NotSupportedYetError` listing every unimplemented option ``material`` uses."""
    reasons = unsupported_features(material)
    if reasons:
        raise NotSupportedYetError(
            f"{material.file}:{material.line}: {material.name} uses options that are not "
            "implemented yet: " + "; ".join(reasons)
        )


# --- Option table ------------------------------------------------------------------------------


class _ArgError(Exception):
    """A bad option argument; the parser adds file, line, column and field."""

    def __init__(self, message: str, pos: int, expected: str, suggestion: str | None = None):
        super().__init__(message)
        self.message, self.pos, self.expected, self.suggestion = message, pos, expected, suggestion


@dataclass(frozen=True)
class _Arg:
    kind: Literal["number", "string", "word", "tuple"]
    text: str  # as written; a string's without its quotes
    pos: int  # offset in the file text
    items: tuple[_Arg, ...] = ()  # a tuple's numbers


@dataclass(frozen=True)
class _Context:
    variables: dict[str, tuple[float, ...]]
    option_pos: int  # offset of the option's name, where argument-count errors point


Converter = Callable[[list[_Arg], _Context], object]


@dataclass(frozen=True)
class _Option:
    name: str  # canonical header name
    field: str  # PrtMaterial field
    convert: Converter
    receivers_only: bool = True
    aliases: tuple[str, ...] = ()


def _describe(arg: _Arg) -> str:
    if arg.kind == "string":
        return f'the string "{arg.text}"'
    if arg.kind == "word":
        return f"the identifier {arg.text}"
    if arg.kind == "tuple":
        return "a parenthesised tuple"
    return arg.text


def _single(args: list[_Arg], ctx: _Context, expected: str) -> _Arg:
    if len(args) != 1:
        raise _ArgError(f"takes one argument, got {len(args)}", ctx.option_pos, expected)
    return args[0]


def _number(arg: _Arg, expected: str) -> float:
    if arg.kind != "number":
        raise _ArgError(f"{_describe(arg)} is not a number", arg.pos, expected)
    value = float(arg.text)
    if not math.isfinite(value):
        raise _ArgError(f"{arg.text} is not finite", arg.pos, expected)
    return value


def _integer(lo: int, hi: int | None = None) -> Converter:
    expected = f"an integer >= {lo}" if hi is None else f"an integer {lo}..{hi}"

    def convert(args: list[_Arg], ctx: _Context) -> int:
        arg = _single(args, ctx, expected)
        if arg.kind != "number" or not _INTEGER_TEXT.fullmatch(arg.text):
            raise _ArgError(f"{_describe(arg)} is not an integer", arg.pos, expected)
        value = int(arg.text)
        if value < lo or (hi is not None and value > hi):
            raise _ArgError(f"{value} is out of range", arg.pos, expected)
        return value

    return convert


def _flag(args: list[_Arg], ctx: _Context) -> bool:
    try:
        return bool(_integer(0, 1)(args, ctx))
    except _ArgError as exc:
        raise _ArgError(exc.message, exc.pos, "0 or 1") from None


def _positive_number(args: list[_Arg], ctx: _Context) -> float:
    expected = "a number > 0"
    arg = _single(args, ctx, expected)
    value = _number(arg, expected)
    if value <= 0:
        raise _ArgError(f"{arg.text} is out of range", arg.pos, expected)
    return value


def _rgb(args: list[_Arg], ctx: _Context) -> RGB:
    expected = "3 numbers >= 0 (r, g, b) or one number >= 0 (grey)"
    if len(args) == 1 and args[0].kind == "tuple":
        args = list(args[0].items)
    if len(args) not in (1, 3):
        raise _ArgError(f"takes 1 or 3 numbers, got {len(args)}", ctx.option_pos, expected)
    values = []
    for arg in args:
        value = _number(arg, expected)
        if value < 0:
            raise _ArgError(f"{arg.text} is negative", arg.pos, expected)
        values.append(value)
    return (values[0],) * 3 if len(values) == 1 else tuple(values)


def _name(arg: _Arg, expected: str) -> str:
    if arg.kind != "string":
        raise _ArgError(f"{_describe(arg)} is not a quoted name", arg.pos, expected)
    if not arg.text.strip():
        raise _ArgError("the name is empty", arg.pos, expected)
    return arg.text


def _string(args: list[_Arg], ctx: _Context) -> str:
    expected = 'a quoted texture name, e.g. "tBump"'
    return _name(_single(args, ctx, expected), expected)


def _strings(args: list[_Arg], ctx: _Context) -> tuple[str, ...]:
    expected = 'one or more quoted texture names, e.g. "tPCA0", "tPCA1"'
    if not args:
        raise _ArgError("takes at least one texture name", ctx.option_pos, expected)
    return tuple(_name(arg, expected) for arg in args)


def _one_of(names: Sequence[str], expected: str, what: str, noun: str) -> Callable:
    """A parser of one name out of ``names`` (quoted or bare, case-insensitive), with the
    nearest name suggested for a misspelt one."""

    def parse(args: list[_Arg], ctx: _Context) -> str:
        arg = _single(args, ctx, expected)
        if arg.kind not in ("string", "word"):
            raise _ArgError(f"{_describe(arg)} is not a {noun}", arg.pos, expected)
        name = arg.text.strip().lower()
        if name not in names:
            near = difflib.get_close_matches(name, list(names), n=1)
            raise _ArgError(
                f"unknown {what} {arg.text!r}", arg.pos, expected, near[0] if near else None
            )
        return name

    return parse


def _sss_material(args: list[_Arg], ctx: _Context) -> str:
    from ..base.materials import MATERIALS

    expected = "a measured material: " + ", ".join(sorted(MATERIALS))
    return _one_of(MATERIALS, expected, "material", "material name")(args, ctx)


_sss_model = _one_of(
    SSS_MODELS, "a subsurface model: " + ", ".join(SSS_MODELS), "subsurface model", "model name"
)


def _bind_frame(args: list[_Arg], ctx: _Context) -> int | str:
    expected = "a frame number >= 0 or a quoted frame name"
    arg = _single(args, ctx, expected)
    if arg.kind == "string":
        return _name(arg, expected)
    try:
        return _integer(0)(args, ctx)
    except _ArgError as exc:
        raise _ArgError(exc.message, exc.pos, expected) from None


def _diffuse(args: list[_Arg], ctx: _Context) -> DiffuseSource:
    if len(args) == 1 and args[0].kind == "string":
        return DiffuseSource.texture(_name(args[0], 'a quoted texture name, e.g. "tBase"'))
    if len(args) == 1 and args[0].kind == "word":
        arg = args[0]
        if arg.text.lower() == "vertexcolor":
            return DiffuseSource.vertex_color()
        value = ctx.variables.get(arg.text)
        if value is None:
            near = difflib.get_close_matches(arg.text, list(ctx.variables), n=1)
            raise _ArgError(
                f"artist variable {arg.text!r} is not declared in the shader",
                arg.pos,
                "a float3 or float global with a literal value, e.g. float3 cBase = {1, 1, 1};",
                near[0] if near else None,
            )
        rgb = (value[0],) * 3 if len(value) == 1 else value
        if min(rgb) < 0:
            raise _ArgError(f"artist variable {arg.text} = {rgb} is negative", arg.pos, ">= 0")
        return DiffuseSource("variable", rgb, arg.text)
    try:
        return DiffuseSource("literal", _rgb(args, ctx))
    except _ArgError as exc:
        expected = (
            "r, g, b or one number (>= 0), an artist variable, VertexColor or a quoted texture"
        )
        raise _ArgError(exc.message, exc.pos, expected) from None


_OPTIONS: tuple[_Option, ...] = (
    _Option("SHOrder", "sh_order", _integer(1, 30)),
    _Option("Rays", "rays", _integer(1)),
    _Option("Bounces", "bounces", _integer(1)),
    _Option("SSS", "sss", _flag),
    _Option("Spectral", "spectral", _flag),
    _Option("HighQualityCPCA", "high_quality_cpca", _flag),
    _Option("PCAWeightVectors", "pca_weight_vectors", _integer(1)),
    _Option("PCAClusters", "pca_clusters", _integer(1)),
    _Option("Dilation", "dilation", _integer(0)),
    _Option("TexTargets", "tex_targets", _strings, aliases=("TextureTargets", "TextureTarget")),
    _Option("DiffuseCoef", "diffuse_coef", _diffuse, receivers_only=False),
    _Option("WSNormals", "ws_normals", _string),
    _Option("Refraction", "refraction", _positive_number),
    _Option("ScatteringCoef", "scattering_coef", _rgb),
    _Option("AbsorptionCoef", "absorption_coef", _rgb, aliases=("AbsorbtionCoef",)),
    _Option("SSSMaterial", "sss_material", _sss_material),
    _Option("BindFrame", "bind_frame", _bind_frame, receivers_only=False),
    _Option("AdaptiveRays", "adaptive_rays", _flag),
    _Option("SSSModel", "sss_model", _sss_model),
)

OPTION_NAMES: tuple[str, ...] = tuple(o.name for o in _OPTIONS)
OPTION_ALIASES: dict[str, str] = {a: o.name for o in _OPTIONS for a in o.aliases}
_OPTION_BY_NAME = {n.lower(): o for o in _OPTIONS for n in (o.name, *o.aliases)}
_SPELLINGS = {n.lower(): n for n in (*OPTION_NAMES, *OPTION_ALIASES)}
_KINDS: dict[str, MaterialKind] = {"receiver": "receiver", "blocker": "blocker"}
_KIND_NAMES = {"receiver": "Receiver", "blocker": "Blocker"}


# --- Source scanning: header block and artist variables ----------------------------------------


class _Locator:
    """File line and column (from 1) of an offset in the text."""

    def __init__(self, text: str, file: str):
        self.file = file
        self.line_starts = [0] + [m.end() for m in re.finditer("\n", text)]

    def where(self, pos: int) -> tuple[int, int]:
        line = bisect.bisect_right(self.line_starts, pos)
        return line, pos - self.line_starts[line - 1] + 1

    def error(self, message: str, pos: int, **details: str | None) -> HeaderError:
        line, column = self.where(pos)
        return HeaderError(message, file=self.file, line=line, column=column, **details)


_BARE_HEADER = re.compile(r"(?:\s|//[^\n]*)*prt", re.IGNORECASE)


def _scan_source(text: str, locator: _Locator) -> tuple[str, tuple[int, int] | None]:
    """The code with comments and string contents blanked, and the header block's span.

    The span runs from after ``/*PRT`` to before its ``*/``; blanking keeps every offset.
    """
    code = list(text)
    block: tuple[int, int] | None = None
    marker_pos = 0
    i, n = 0, len(text)
    while i < n:
        if text.startswith("//", i):
            blank_to = text.find("\n", i)
            blank_from, blank_to = i, n if blank_to < 0 else blank_to
            i = blank_to
        elif text.startswith("/*", i):
            is_header = _is_header_marker(text, i, locator)
            close = text.find("*/", i + 2)
            if close < 0:
                what = "PRT header block /*PRT" if is_header else "block comment"
                raise locator.error(f"unterminated {what}", i, expected="a closing */")
            if is_header:
                if block is not None:
                    first_line = locator.where(marker_pos)[0]
                    raise locator.error(
                        f"a second /*PRT header block (the first is at line {first_line})",
                        i,
                        expected="one PRT header block per shader",
                    )
                block, marker_pos = (i + len("/*PRT"), close), i
            blank_from, blank_to = i, close + 2
            i = blank_to
        elif text[i] == '"':  # keep the quotes, blank the contents (a string ends at its line)
            close = text.find('"', i + 1)
            newline = text.find("\n", i + 1)
            if close < 0 or 0 <= newline < close:
                close = n if newline < 0 else newline
            blank_from, blank_to = i + 1, close
            i = close + 1
        else:
            i += 1
            continue
        for j in range(blank_from, blank_to):
            if code[j] != "\n":
                code[j] = " "
    return "".join(code), block


def _is_header_marker(text: str, pos: int, locator: _Locator) -> bool:
    """Whether the ``/*`` at ``pos`` opens the PRT header: ``/*PRT`` alone on its line."""
    if not text.startswith("/*PRT", pos):
        return False
    line_start = text.rfind("\n", 0, pos) + 1
    line_end = text.find("\n", pos)
    line_end = len(text) if line_end < 0 else line_end
    after = text[pos + len("/*PRT") : line_end]
    if text[line_start:pos].strip():
        return False
    if not after.strip():
        return True
    if after[0].isspace():
        raise locator.error(
            "the /*PRT marker must be alone on its line",
            pos,
            expected="/*PRT, then the PRT materials on the following lines",
        )
    return False  # e.g. /*PRTX: an ordinary comment


_NUMBER = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
_HLSL_NUMBER = re.compile(_NUMBER + r"[fFhH]?")
_INTEGER_TEXT = re.compile(r"[+-]?\d+")
_DECLARATION = re.compile(
    r"(?<![\w.])(?:(?:uniform|static|const|extern|shared|volatile)\s+)*"
    r"(?P<type>float3|float)\s+(?P<name>[A-Za-z_]\w*)\s*"
    r"(?::\s*[A-Za-z_]\w*\s*)?(?:<[^<>]*>\s*)?=\s*(?P<init>[^;]*);"
)
_LITERAL_FORM = re.compile(r"\{(?P<braced>.*)\}|float3?\s*\((?P<call>.*)\)", re.DOTALL)


def _artist_variables(code: str, locator: _Locator) -> dict[str, tuple[float, ...]]:
    """The ``float3``/``float`` globals with literal initialisers, in declaration order."""
    variables: dict[str, tuple[float, ...]] = {}
    declared_at: dict[str, int] = {}
    for match in _DECLARATION.finditer(code):
        start = match.start()
        depth = sum(code.count(c, 0, start) for c in "{(") - sum(
            code.count(c, 0, start) for c in "})"
        )
        if depth:
            continue
        name, kind = match["name"], match["type"]
        value = _literal_value(kind, match["init"].strip())
        if value == ():
            expected = f"{kind} {name} = {{r, g, b}};" if kind == "float3" else f"float {name} = v;"
            raise locator.error(
                f"malformed artist variable declaration of {kind} {name}",
                match.start("init"),
                field=name,
                expected=expected,
            )
        if value is None:
            continue  # an expression, not an artist variable
        if name in declared_at:
            first_line = locator.where(declared_at[name])[0]
            raise locator.error(
                f"artist variable {name} is declared twice (first at line {first_line})",
                match.start("name"),
                field=name,
                expected="one declaration per variable",
            )
        declared_at[name] = match.start("name")
        variables[name] = value
    return variables


def _literal_value(kind: str, init: str) -> tuple[float, ...] | None:
    """The numbers of a literal initialiser; ``()`` if malformed, ``None`` if not a literal."""
    size = 3 if kind == "float3" else 1
    form = _LITERAL_FORM.fullmatch(init)
    if form is None:
        if init.startswith("{") or re.match(r"float3?\s*\(", init):
            return ()
        if _HLSL_NUMBER.fullmatch(init):
            return (float(init.rstrip("fFhH")),) * size
        return None
    inner = form["braced"] if form["braced"] is not None else form["call"]
    parts = [p.strip() for p in inner.split(",")]
    if len(parts) != size or not all(_HLSL_NUMBER.fullmatch(p) for p in parts):
        return ()
    values = tuple(float(p.rstrip("fFhH")) for p in parts)
    return values if all(math.isfinite(v) for v in values) else ()


# --- Header tokens and grammar -----------------------------------------------------------------


@dataclass(frozen=True)
class _Token:
    kind: Literal["word", "number", "string", "(", ")", ",", "end"]
    text: str  # as written; a string's without its quotes
    pos: int  # offset in the file text


_TOKEN = re.compile(
    r"(?P<space>\s+)"
    r"|(?P<comment>//[^\n]*)"
    rf"|(?P<number>{_NUMBER})(?![\w.])"
    r"|(?P<word>[A-Za-z_]\w*)"
    r'|"(?P<string>[^"\n]*)"'
    r'|(?P<unterminated>"[^"\n]*)'
    r"|(?P<punct>[(),])"
)
_GARBAGE = re.compile(r"[^\s(),\"]+|.")


def _tokenize(text: str, start: int, end: int, locator: _Locator) -> list[_Token]:
    tokens = []
    pos = start
    while pos < end:
        match = _TOKEN.match(text, pos, end)
        if match is None:
            bad = _GARBAGE.match(text, pos, end).group()
            raise locator.error(
                f"unexpected {bad!r} in the PRT header",
                pos,
                expected="PRT materials and Name(arguments) options",
            )
        kind = match.lastgroup
        if kind == "unterminated":
            raise locator.error("unterminated string", pos, expected='a closing " on the same line')
        if kind in ("number", "word", "string"):
            tokens.append(_Token(kind, match[kind], pos))
        elif kind == "punct":
            tokens.append(_Token(match[kind], match[kind], pos))
        pos = match.end()
    tokens.append(_Token("end", "", end))
    return tokens


class _HeaderParser:
    """Recursive descent over the header's tokens::

    header   := material*
    material := ("Prt" TYPE INDEX | "Prt" TYPEINDEX | "PrtTYPE" INDEX | "PrtTYPEINDEX") option*
    option   := NAME "(" [arg ("," arg)*] ")"
    arg      := NUMBER | STRING | IDENTIFIER | "(" NUMBER ("," NUMBER)* ")"
    """

    def __init__(self, tokens: list[_Token], locator: _Locator, variables: dict):
        self.tokens, self.at = tokens, 0
        self.locator, self.variables = locator, variables

    def _peek(self) -> _Token:
        return self.tokens[self.at]

    def _next(self) -> _Token:
        token = self.tokens[self.at]
        self.at += token.kind != "end"
        return token

    def _error(self, message: str, pos: int, **details: str | None) -> HeaderError:
        return self.locator.error(message, pos, **details)

    def parse(self) -> tuple[PrtMaterial, ...]:
        materials: list[PrtMaterial] = []
        by_index: dict[int, PrtMaterial] = {}
        while (token := self._peek()).kind != "end":
            if token.kind != "word" or not token.text.lower().startswith("prt"):
                near = _near_material_name(token.text) if token.kind == "word" else None
                raise self._error(
                    f"expected a PRT material, found {token.text!r}",
                    token.pos,
                    expected="PrtReceiverN or PrtBlockerN",
                    suggestion=near,
                )
            material, pos = self._material()
            first = by_index.get(material.index)
            if first is not None:
                raise self._error(
                    f"PRT material index {material.index} is already used by {first.name} "
                    f"at line {first.line}",
                    pos,
                    expected=f"a distinct index 0..{MAX_PRT_MATERIALS - 1}",
                )
            by_index[material.index] = material
            materials.append(material)
        return tuple(materials)

    def _material(self) -> tuple[PrtMaterial, int]:
        start = self._next()
        line = self.locator.where(start.pos)[0]
        type_text, type_pos = start.text[3:], start.pos + 3
        if not type_text:
            token = self._peek()
            if token.kind != "word":
                raise self._error(
                    "missing PRT type after Prt",
                    token.pos if token.kind != "end" else start.pos,
                    expected="Receiver or Blocker",
                )
            self._next()
            type_text, type_pos = token.text, token.pos
        typed = re.fullmatch(r"([A-Za-z]+)(\d*)", type_text)
        kind = _KINDS.get(typed[1].lower()) if typed else None
        if kind is None:
            word = typed[1] if typed else type_text
            near = difflib.get_close_matches(word.lower(), list(_KINDS), n=1)
            raise self._error(
                f"unknown PRT type {word!r}",
                type_pos,
                expected="Receiver or Blocker",
                suggestion=_KIND_NAMES[near[0]] if near else None,
            )
        expected_index = f"an integer index 0..{MAX_PRT_MATERIALS - 1}"
        if typed[2]:
            index_text, index_pos = typed[2], type_pos + len(typed[1])
        else:
            token = self._peek()
            if token.kind != "number":
                raise self._error(
                    f"missing index of Prt{_KIND_NAMES[kind]}",
                    start.pos,
                    expected=f"{expected_index}, e.g. Prt{_KIND_NAMES[kind]}0",
                )
            self._next()
            index_text, index_pos = token.text, token.pos
        if not _INTEGER_TEXT.fullmatch(index_text) or not 0 <= int(index_text) < MAX_PRT_MATERIALS:
            raise self._error(
                f"bad PRT material index {index_text}", index_pos, expected=expected_index
            )
        values, explicit = self._options(kind)
        material = PrtMaterial(
            index=int(index_text),
            kind=kind,
            explicit=frozenset(explicit),
            line=line,
            file=self.locator.file,
            **values,
        )
        return material, start.pos

    def _options(self, kind: MaterialKind) -> tuple[dict[str, object], dict[str, int]]:
        values: dict[str, object] = {}
        given: dict[str, int] = {}  # canonical name -> offset where it was given
        while (token := self._peek()).kind == "word" and not token.text.lower().startswith("prt"):
            self._next()
            option = _OPTION_BY_NAME.get(token.text.lower())
            if option is None:
                near = difflib.get_close_matches(token.text.lower(), list(_SPELLINGS), n=1)
                raise self._error(
                    f"unknown option {token.text!r}",
                    token.pos,
                    expected="one of " + ", ".join(OPTION_NAMES),
                    suggestion=(
                        _OPTION_BY_NAME[near[0]].name if near else _near_material_name(token.text)
                    ),
                )
            if option.name in given:
                first_line, first_column = self.locator.where(given[option.name])
                raise self._error(
                    f"given twice in one material (first at line {first_line}, "
                    f"column {first_column})",
                    token.pos,
                    field=option.name,
                    expected="each option at most once per material",
                )
            if kind == "blocker" and option.receivers_only:
                raise self._error(
                    "applies to receivers only",
                    token.pos,
                    field=option.name,
                    expected="only BindFrame and DiffuseCoef on a blocker",
                )
            opening = self._next()
            if opening.kind != "(":
                raise self._error(
                    f"missing '(' after {token.text}",
                    opening.pos if opening.kind != "end" else token.pos,
                    field=option.name,
                    expected=f"{option.name}(arguments)",
                )
            args = self._args(opening, option.name)
            try:
                values[option.field] = option.convert(args, _Context(self.variables, token.pos))
            except _ArgError as exc:
                raise self._error(
                    exc.message,
                    exc.pos,
                    field=option.name,
                    expected=exc.expected,
                    suggestion=exc.suggestion,
                ) from None
            given[option.name] = token.pos
        if token.kind not in ("word", "end"):
            raise self._error(
                f"unexpected {token.text!r}",
                token.pos,
                expected="an option Name(arguments) or the next PRT material",
            )
        return values, given

    def _args(self, opening: _Token, option: str, numbers_only: bool = False) -> list[_Arg]:
        """The arguments after ``opening`` up to its ``)``; a nested tuple takes numbers only."""
        args: list[_Arg] = []
        if self._peek().kind == ")":
            self._next()
            return args
        while True:
            token = self._next()
            if token.kind == "end":
                raise self._unclosed(opening, option)
            if token.kind in ("number", "string", "word") and not (
                numbers_only and token.kind != "number"
            ):
                args.append(_Arg(token.kind, token.text, token.pos))
            elif token.kind == "(" and not numbers_only:
                items = self._args(token, option, numbers_only=True)
                args.append(_Arg("tuple", "", token.pos, tuple(items)))
            else:
                raise self._error(
                    f"unexpected {token.text!r} in the arguments",
                    token.pos,
                    field=option,
                    expected="a number" if numbers_only else "a number, a string or a name",
                )
            token = self._next()
            if token.kind == ")":
                return args
            if token.kind in ("end", "word"):
                raise self._unclosed(opening, option)
            if token.kind != ",":
                raise self._error(
                    f"unexpected {token.text!r} in the arguments",
                    token.pos,
                    field=option,
                    expected="',' or ')'",
                )

    def _unclosed(self, opening: _Token, option: str) -> HeaderError:
        return self._error(
            "unclosed parenthesis", opening.pos, field=option, expected="a closing ')'"
        )


def _near_material_name(word: str) -> str | None:
    """The material word nearest ``word`` (a misspelt ``PrtReceiver0``), if any is close."""
    stem = re.sub(r"\d+$", "", word).lower()
    near = difflib.get_close_matches(stem, ["prtreceiver", "prtblocker"], n=1)
    return {"prtreceiver": "PrtReceiver", "prtblocker": "PrtBlocker"}[near[0]] if near else None


def _as_rgb(value: float | Sequence[float], name: str) -> RGB:
    """``value`` as three finite numbers >= 0; one number means grey."""
    values = (value,) * 3 if isinstance(value, (int, float)) else tuple(value)
    if len(values) != 3 or not all(
        isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 for v in values
    ):
        raise ValueError(f"{name}: expected 3 finite numbers >= 0 or one, got {value!r}")
    return tuple(float(v) for v in values)


def _format_numbers(values: Sequence[float]) -> str:
    return ", ".join(repr(float(v)) for v in values)


def _quote(name: str) -> str:
    return f'"{name}"'
