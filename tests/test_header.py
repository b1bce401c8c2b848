"""Tests of the PRT shader-header language (sushi_prt.config.header)."""

from __future__ import annotations

import dataclasses

import pytest

from sushi_prt.base.errors import HeaderError, NotSupportedYetError
from sushi_prt.config.header import (
    MAX_PRT_MATERIALS,
    OPTION_ALIASES,
    OPTION_NAMES,
    DiffuseSource,
    PrtMaterial,
    check_supported,
    format_option,
    ignored_options,
    parse_shader_file,
    parse_shader_text,
    unsupported_features,
)

FILE = "bad.fx"
PREAMBLE = "// a shader\nfloat4x4 mWorld;\n\n/*PRT\n"  # the header's first line is file line 5
HEADER_LINE = 5


def shader(body: str, before: str = "") -> str:
    """A shader whose header block holds ``body``, starting at file line ``HEADER_LINE``."""
    return before + PREAMBLE + body + "\n*/\nfloat4 main() : COLOR { return 1; }\n"


def receiver(options: str, before: str = "") -> PrtMaterial:
    return parse_shader_text(shader("PrtReceiver0 " + options, before)).receiver(0)


def header_error(body: str, before: str = "") -> HeaderError:
    with pytest.raises(HeaderError) as info:
        parse_shader_text(shader(body, before), file=FILE)
    err = info.value
    assert FILE in str(err)
    return err


# --- Parsing -----------------------------------------------------------------------------------


def test_talk_receiver_line():
    m = receiver("SHOrder(6) Rays(2048) Bounces(3) SSS(1) Spectral(1)")
    assert (m.index, m.kind, m.sh_order, m.rays, m.bounces) == (0, "receiver", 6, 2048, 3)
    assert m.sss is True and m.spectral is True
    assert m.explicit == {"SHOrder", "Rays", "Bounces", "SSS", "Spectral"}
    assert m.line == HEADER_LINE


def test_defaults_when_options_are_omitted():
    m = receiver("")
    assert m == PrtMaterial(index=0, kind="receiver")
    assert (m.sh_order, m.rays, m.bounces, m.sss, m.spectral) == (3, 1024, 1, False, False)
    assert m.high_quality_cpca is m.pca_weight_vectors is m.pca_clusters is m.dilation is None
    assert m.tex_targets == ()
    assert m.diffuse_coef == DiffuseSource("literal", (1.0, 1.0, 1.0))
    assert m.ws_normals is m.scattering_coef is m.absorption_coef is m.bind_frame is None
    assert m.refraction == 1.3
    assert m.explicit == frozenset()


@pytest.mark.parametrize(
    "text, kind, index",
    [
        ("PrtReceiver0", "receiver", 0),
        ("PrtBlocker0", "blocker", 0),
        ("Prt Receiver 0 SHOrder(6)", "receiver", 0),
        ("Prt Blocker 1", "blocker", 1),
        ("Prt\n  Receiver\n  7", "receiver", 7),
        ("Prt Receiver3", "receiver", 3),
        ("PrtBlocker 2", "blocker", 2),
        ("prtreceiver15", "receiver", 15),
        ("PRTBLOCKER4", "blocker", 4),
    ],
)
def test_material_forms(text, kind, index):
    (m,) = parse_shader_text(shader(text))
    assert (m.kind, m.index, m.line) == (kind, index, HEADER_LINE)


def test_long_form_with_options():
    m = parse_shader_text(shader("Prt Receiver 0 SHOrder(6) Rays(64)")).receiver(0)
    assert (m.sh_order, m.rays) == (6, 64)


def test_target_settings():
    m = receiver(
        "HighQualityCPCA(1) PCAWeightVectors(7) PCAClusters(1) Dilation(2)\n"
        '  TexTargets("tPCA0", "tPCA1")'
    )
    assert (m.high_quality_cpca, m.pca_weight_vectors, m.pca_clusters) == (True, 7, 1)
    assert m.dilation == 2
    assert m.tex_targets == ("tPCA0", "tPCA1")
    assert m.explicit == {
        "HighQualityCPCA",
        "PCAWeightVectors",
        "PCAClusters",
        "Dilation",
        "TexTargets",
    }


@pytest.mark.parametrize("spelling", ["TexTargets", "TextureTargets", "TextureTarget"])
def test_tex_targets_spellings(spelling):
    m = receiver(f'{spelling}("tPCA0")')
    assert m.tex_targets == ("tPCA0",)
    assert m.explicit == {"TexTargets"}


def test_talk_material_settings():
    m = receiver(
        'SSS(1) DiffuseCoef("tBase") WSNormals("tBump") Refraction(1.5)\n'
        "                ScatteringCoef(1.19, 1.62, 2.0) AbsorbtionCoef(0.021, 0.041, 0.071)"
    )
    assert m.diffuse_coef == DiffuseSource.texture("tBase")
    assert m.ws_normals == "tBump"
    assert m.refraction == 1.5
    assert m.scattering_coef == (1.19, 1.62, 2.0)
    assert m.absorption_coef == (0.021, 0.041, 0.071)
    assert "AbsorptionCoef" in m.explicit


def test_absorption_coef_canonical_spelling():
    assert receiver("AbsorptionCoef(1, 2, 3)").absorption_coef == (1.0, 2.0, 3.0)
    assert OPTION_ALIASES["AbsorbtionCoef"] == "AbsorptionCoef"


def test_single_number_is_grey():
    m = receiver("ScatteringCoef(2) AbsorptionCoef(0.5)")
    assert m.scattering_coef == (2.0, 2.0, 2.0)
    assert m.absorption_coef == (0.5, 0.5, 0.5)


def test_numbers_with_exponents():
    m = receiver("Refraction(15e-1) ScatteringCoef(1e-2, .5, 2.) AbsorptionCoef(+1E+1, 0, 0.0)")
    assert m.refraction == 1.5
    assert m.scattering_coef == (0.01, 0.5, 2.0)
    assert m.absorption_coef == (10.0, 0.0, 0.0)


VARIABLES = """\
uniform float3 cBase : DIFFUSE < string UIWidget = "Color"; float UIMin = 0; > = {0.8, 0.6, 0.4};
static const float fGrey = 0.25f;
float3 cCtor = float3(0.1, 0.2, 0.3);
float notArtist = 1.0 / 3.0;
"""


@pytest.mark.parametrize(
    "arg, expected",
    [
        ("(0.5, 0.25, 1)", DiffuseSource.literal((0.5, 0.25, 1.0))),
        ("0.5, 0.25, 1", DiffuseSource.literal((0.5, 0.25, 1.0))),
        ("0.5", DiffuseSource.literal(0.5)),
        ("cBase", DiffuseSource.variable("cBase", (0.8, 0.6, 0.4))),
        ("fGrey", DiffuseSource.variable("fGrey", 0.25)),
        ("cCtor", DiffuseSource.variable("cCtor", (0.1, 0.2, 0.3))),
        ("VertexColor", DiffuseSource.vertex_color()),
        ("vertexcolor", DiffuseSource.vertex_color()),
        ('"tBase"', DiffuseSource.texture("tBase")),
    ],
)
def test_diffuse_coef_sources(arg, expected):
    m = receiver(f"DiffuseCoef({arg})", before=VARIABLES)
    assert m.diffuse_coef == expected
    assert m.explicit == {"DiffuseCoef"}


def test_diffuse_variable_value_can_be_overridden():
    source = receiver("DiffuseCoef(cBase)", before=VARIABLES).diffuse_coef
    assert source.with_value((0.1, 0.2, 0.3)) == DiffuseSource("variable", (0.1, 0.2, 0.3), "cBase")
    assert source.with_value(1) == DiffuseSource("variable", (1.0, 1.0, 1.0), "cBase")
    with pytest.raises(ValueError, match="rgb"):
        source.with_value((1, 2))
    with pytest.raises(ValueError, match="DiffuseCoef"):
        DiffuseSource.texture("tBase").with_value(1)


def test_artist_variables():
    header = parse_shader_text(VARIABLES + "float3 local() { float3 x = {1, 2}; return x; }\n")
    assert header.variables == {
        "cBase": (0.8, 0.6, 0.4),
        "fGrey": (0.25,),
        "cCtor": (0.1, 0.2, 0.3),
    }
    assert len(header) == 0


@pytest.mark.parametrize("text, expected", [("BindFrame(12)", 12), ('BindFrame("pose")', "pose")])
def test_bind_frame(text, expected):
    assert receiver(text).bind_frame == expected
    (blocker,) = parse_shader_text(shader("PrtBlocker0 " + text))
    assert blocker.bind_frame == expected
    assert blocker.explicit == {"BindFrame"}


def test_case_insensitive_option_names_report_canonical_names():
    m = receiver('shorder(4) sss(0) WSNORMALS("n")')
    assert m.sh_order == 4
    assert m.explicit == {"SHOrder", "SSS", "WSNormals"}


def test_comments_blank_lines_and_options_over_several_lines():
    header = parse_shader_text(
        shader(
            "// outdoor transfer\n"
            "PrtReceiver0 SHOrder(6) // order six\n"
            "\n"
            "      Rays(64)\n"
            "  // indoor transfer\n"
            "PrtReceiver1\n"
            "    Rays(\n"
            "      32 )"
        )
    )
    first, second = header
    assert (first.sh_order, first.rays, first.line) == (6, 64, HEADER_LINE + 1)
    assert (second.rays, second.line) == (32, HEADER_LINE + 5)


@pytest.mark.parametrize(
    "body, kinds",
    [
        ("PrtBlocker0\nPrtBlocker1", {0: "blocker", 1: "blocker"}),  # indoor blocker
        ("PrtBlocker1", {1: "blocker"}),  # outdoor blocker
        ("PrtReceiver0\nPrtReceiver1", {0: "receiver", 1: "receiver"}),  # indoor/outdoor receiver
        ("PrtReceiver0 PrtBlocker1", {0: "receiver", 1: "blocker"}),  # one line
    ],
)
def test_talk_multiple_materials(body, kinds):
    header = parse_shader_text(shader(body), file="floor.fx")
    assert header.indices() == tuple(kinds)
    assert {m.index: m.kind for m in header} == kinds
    for index, kind in kinds.items():
        material = header.receiver(index) if kind == "receiver" else header.blocker(index)
        assert material.index == index and material.file == "floor.fx"
        assert header.material(index) is material


def test_header_lookups():
    header = parse_shader_text(shader("PrtReceiver1 SHOrder(4)\nPrtBlocker0"))
    assert header.indices() == (0, 1)
    assert [m.index for m in header.receivers] == [1]
    assert [m.index for m in header.blockers] == [0]
    with pytest.raises(KeyError, match="blocker"):
        header.receiver(0)
    with pytest.raises(KeyError, match="no PRT material of index 5"):
        header.blocker(5)


def test_no_header_block_means_no_materials():
    header = parse_shader_text("float3 cBase = {1, 1, 1};\n/* just a comment */\n", file="x.fx")
    assert header.materials == () and header.file == "x.fx"
    assert header.variables == {"cBase": (1.0, 1.0, 1.0)}
    assert len(parse_shader_text("/*PRT\n*/\n")) == 0


def test_bare_header_text():
    header = parse_shader_text("PrtReceiver0 SHOrder(3)\nPrtBlocker1")
    assert header.receiver(0).sh_order == 3
    assert header.blocker(1).line == 2
    assert header.variables == {}


def test_header_marker_with_spaces_and_a_prt_word_elsewhere():
    text = "  /*PRT   \nPrtReceiver2\n*/\n/*PRTS is not a header*/\n"
    assert parse_shader_text(text).indices() == (2,)


def test_parse_shader_file(tmp_path):
    path = tmp_path / "statue.fx"
    path.write_text(
        "// statue shader\n"
        'uniform float3 cSkin < string UIWidget = "Color"; > = {0.9f, 0.7f, 0.6f};\n'
        "\n"
        "/*PRT\n"
        "PrtReceiver0 SHOrder(6) Rays(2048) DiffuseCoef(cSkin)\n"
        "             SSS(1) ScatteringCoef(1.19, 1.62, 2.0) BindFrame(0)\n"
        "PrtReceiver1 SHOrder(6) DiffuseCoef(cSkin) BindFrame(30)\n"
        "*/\n"
        "float4 main(float3 n : NORMAL) : COLOR { float k = 0.5; return k; }\n",
        encoding="utf-8",
    )
    header = parse_shader_file(path)
    assert header.file == str(path)
    full, small = header
    assert (full.line, small.line) == (5, 7)
    assert full.file == str(path)
    assert full.diffuse_coef == DiffuseSource("variable", (0.9, 0.7, 0.6), "cSkin")
    assert (full.bind_frame, small.bind_frame) == (0, 30)
    assert full.sss and not small.sss
    assert header.variables == {"cSkin": (0.9, 0.7, 0.6)}


def test_unreadable_file_is_a_header_error(tmp_path):
    missing = tmp_path / "missing.fx"
    with pytest.raises(HeaderError) as info:
        parse_shader_file(missing)
    assert info.value.file == str(missing)
    assert "missing.fx" in str(info.value)


@pytest.mark.parametrize(
    "options",
    [
        "",
        'SHOrder(6) Rays(2048) Bounces(3) SSS(1) Spectral(0) TexTargets("a", "b")',
        'HighQualityCPCA(0) PCAWeightVectors(7) PCAClusters(2) Dilation(0) WSNormals("n")',
        'DiffuseCoef(0.5, 0.25, 1.0) Refraction(1.5) ScatteringCoef(1, 2, 3) BindFrame("p")',
        "DiffuseCoef(cBase) AbsorptionCoef(0.021, 0.041, 0.071) BindFrame(3)",
        "DiffuseCoef(VertexColor)",
        'DiffuseCoef("tBase")',
        "Rays(512) AdaptiveRays(1)",
        "SSS(1) SSSMaterial(skin1) SSSModel(walk)",
    ],
)
def test_header_text_round_trips(options):
    m = receiver(options, before=VARIABLES)
    again = parse_shader_text(VARIABLES + "/*PRT\n" + m.header_text() + "\n*/").receiver(0)
    assert again == m


def test_option_names():
    assert OPTION_NAMES[:5] == ("SHOrder", "Rays", "Bounces", "SSS", "Spectral")
    assert len(OPTION_NAMES) == 19
    assert "AbsorbtionCoef" not in OPTION_NAMES
    assert format_option(receiver("AbsorbtionCoef(1)"), "AbsorbtionCoef") == (
        "AbsorptionCoef(1.0, 1.0, 1.0)"
    )


# --- Errors ------------------------------------------------------------------------------------

# (header body, line within the body, column, field, suggestion, text in the message)
ERRORS = [
    # unknown option / type, with suggestions
    ("PrtReceiver0 SHOrdr(6)", 1, 14, None, "SHOrder", "unknown option 'SHOrdr'"),
    ("PrtReceiver0 Bounce(2)", 1, 14, None, "Bounces", "unknown option"),
    ('PrtReceiver0 TexTarget("a")', 1, 14, None, "TexTargets", "unknown option"),
    ("PrtReceiver0 Frobnicate(1)", 1, 14, None, None, "unknown option"),
    ("PrtReciever0", 1, 4, None, "Receiver", "unknown PRT type 'Reciever'"),
    ("Prt Blokker 1", 1, 5, None, "Blocker", "unknown PRT type"),
    ("PrtReceiver0\nPtrReceiver1", 2, 1, None, "PrtReceiver", "unknown option"),
    ("PtrReceiver0", 1, 1, None, "PrtReceiver", "expected a PRT material"),
    ("SHOrder(3)", 1, 1, None, None, "expected a PRT material"),
    # missing pieces
    ("PrtReceiver SHOrder(3)", 1, 1, None, None, "missing index"),
    ("Prt Receiver\n  SHOrder(3)", 1, 1, None, None, "missing index"),
    ("Prt 0", 1, 5, None, None, "missing PRT type"),
    ("PrtReceiver16", 1, 12, None, None, "bad PRT material index 16"),
    ("Prt Receiver -1", 1, 14, None, None, "bad PRT material index -1"),
    ("Prt Receiver 1.5", 1, 14, None, None, "bad PRT material index"),
    # malformed syntax
    ("PrtReceiver0 SHOrder(6", 1, 21, "SHOrder", None, "unclosed parenthesis"),
    ("PrtReceiver0 Rays(2048 Bounces(3)", 1, 18, "Rays", None, "unclosed parenthesis"),
    ("PrtReceiver0 DiffuseCoef((1, 1, 1)", 1, 25, "DiffuseCoef", None, "unclosed"),
    ("PrtReceiver0 SHOrder 6", 1, 22, "SHOrder", None, "missing '('"),
    ("PrtReceiver0 SHOrder", 1, 14, "SHOrder", None, "missing '('"),
    ("PrtReceiver0 SHOrder(6) @", 1, 25, None, None, "unexpected '@'"),
    ("PrtReceiver0 ... SHOrder(6)", 1, 14, None, None, "unexpected '...'"),
    ("PrtReceiver0 SHOrder(6) 7", 1, 25, None, None, "unexpected '7'"),
    ("PrtReceiver0 Rays(2048f)", 1, 19, None, None, "unexpected '2048f'"),
    ("PrtReceiver0 SHOrder(6 7)", 1, 24, "SHOrder", None, "unexpected '7'"),
    ("PrtReceiver0 SHOrder(6,)", 1, 24, "SHOrder", None, "unexpected ')'"),
    ('PrtReceiver0\n  DiffuseCoef("tBase)', 2, 15, None, None, "unterminated string"),
    # wrong argument count or type
    ("PrtReceiver0 SHOrder(2.5)", 1, 22, "SHOrder", None, "2.5 is not an integer"),
    ('PrtReceiver0 SHOrder("6")', 1, 22, "SHOrder", None, 'the string "6" is not an integer'),
    ("PrtReceiver0 SHOrder(six)", 1, 22, "SHOrder", None, "not an integer"),
    ("PrtReceiver0 SHOrder(6, 7)", 1, 14, "SHOrder", None, "takes one argument, got 2"),
    ("PrtReceiver0 SHOrder()", 1, 14, "SHOrder", None, "takes one argument, got 0"),
    ("PrtReceiver0 ScatteringCoef(1,2)", 1, 14, "ScatteringCoef", None, "got 2"),
    ('PrtReceiver0 ScatteringCoef(1, "2", 3)', 1, 32, "ScatteringCoef", None, "not a number"),
    ("PrtReceiver0 DiffuseCoef((1, 1))", 1, 14, "DiffuseCoef", None, "got 2"),
    ("PrtReceiver0 DiffuseCoef((1, x, 1))", 1, 30, "DiffuseCoef", None, "unexpected 'x'"),
    ("PrtReceiver0 TexTargets(tPCA0)", 1, 25, "TexTargets", None, "not a quoted name"),
    ("PrtReceiver0 TexTargets()", 1, 14, "TexTargets", None, "at least one"),
    ('PrtReceiver0 WSNormals("")', 1, 24, "WSNormals", None, "empty"),
    ("PrtReceiver0 BindFrame(1.5)", 1, 24, "BindFrame", None, "not an integer"),
    ("PrtReceiver0 Refraction(1e999)", 1, 25, "Refraction", None, "not finite"),
    # out of range
    ("PrtReceiver0 SHOrder(0)", 1, 22, "SHOrder", None, "out of range"),
    ("PrtReceiver0 SHOrder(31)", 1, 22, "SHOrder", None, "out of range"),
    ("PrtReceiver0 Rays(0)", 1, 19, "Rays", None, "out of range"),
    ("PrtReceiver0 Bounces(0)", 1, 22, "Bounces", None, "out of range"),
    ("PrtReceiver0 SSS(2)", 1, 18, "SSS", None, "out of range"),
    ("PrtReceiver0 Spectral(-1)", 1, 23, "Spectral", None, "out of range"),
    ("PrtReceiver0 HighQualityCPCA(3)", 1, 30, "HighQualityCPCA", None, "out of range"),
    ("PrtReceiver0 PCAWeightVectors(0)", 1, 31, "PCAWeightVectors", None, "out of range"),
    ("PrtReceiver0 PCAClusters(0)", 1, 26, "PCAClusters", None, "out of range"),
    ("PrtReceiver0 Dilation(-1)", 1, 23, "Dilation", None, "out of range"),
    ("PrtReceiver0 BindFrame(-1)", 1, 24, "BindFrame", None, "out of range"),
    ("PrtReceiver0 AdaptiveRays(2)", 1, 27, "AdaptiveRays", None, "out of range"),
    ("PrtReceiver0 ScatteringCoef(1, -2, 3)", 1, 32, "ScatteringCoef", None, "negative"),
    ("PrtReceiver0 AbsorbtionCoef(-1)", 1, 29, "AbsorptionCoef", None, "negative"),
    ("PrtReceiver0 DiffuseCoef(1, 1, -1)", 1, 32, "DiffuseCoef", None, "negative"),
    ("PrtReceiver0 Refraction(0)", 1, 25, "Refraction", None, "out of range"),
    ("PrtReceiver0 Refraction(-1.3)", 1, 25, "Refraction", None, "out of range"),
    # duplicates, blockers, variables
    ("PrtReceiver0\nPrtBlocker0", 2, 1, None, None, f"at line {HEADER_LINE}"),
    ("PrtReceiver3 SHOrder(3)\nPrt Receiver 3", 2, 1, None, None, "index 3 is already used"),
    ("PrtReceiver0 SHOrder(3) SHOrder(4)", 1, 25, "SHOrder", None, "given twice"),
    ('PrtReceiver0 TexTargets("a")\n  TextureTargets("b")', 2, 3, "TexTargets", None, "twice"),
    ("PrtReceiver0 DiffuseCoef(cBase)", 1, 26, "DiffuseCoef", None, "'cBase' is not declared"),
    ("PrtBlocker0 SHOrder(3)", 1, 13, "SHOrder", None, "applies to receivers only"),
    ("PrtBlocker0 BindFrame(0) Rays(16)", 1, 26, "Rays", None, "receivers only"),
]


@pytest.mark.parametrize("body, line, column, field, suggestion, message", ERRORS)
def test_header_errors(body, line, column, field, suggestion, message):
    err = header_error(body)
    assert (err.line, err.column) == (HEADER_LINE - 1 + line, column), str(err)
    assert err.field == field
    assert err.suggestion == suggestion
    assert err.expected
    assert message in err.message
    assert err.file == FILE


def test_undeclared_variable_suggests_a_declared_one():
    err = header_error("PrtReceiver0 DiffuseCoef(cBas)", before="float3 cBase = {1, 1, 1};\n")
    assert (err.line, err.column, err.field) == (HEADER_LINE + 1, 26, "DiffuseCoef")
    assert err.suggestion == "cBase"


def test_negative_artist_variable():
    err = header_error("PrtReceiver0 DiffuseCoef(c)", before="float3 c = {1, -1, 1};\n")
    assert (err.field, err.column) == ("DiffuseCoef", 26)
    assert "negative" in err.message


@pytest.mark.parametrize(
    "declaration, column",
    [
        ("float3 c = {1, 2};", 12),
        ("uniform float3 c : DIFFUSE = {1, 2, x};", 30),
        ("float3 c = float3(1, 2);", 12),
        ("float c = {1, 2};", 11),
    ],
)
def test_malformed_artist_variable(declaration, column):
    err = header_error("PrtReceiver0", before="\n" + declaration + "\n")
    assert (err.line, err.column, err.field) == (2, column, "c")
    assert "malformed artist variable" in err.message


def test_artist_variable_declared_twice():
    err = header_error("PrtReceiver0", before="float3 c = {1, 1, 1};\nfloat c = 2;\n")
    assert (err.line, err.column, err.field) == (2, 7, "c")


def test_unterminated_header_block():
    with pytest.raises(HeaderError) as info:
        parse_shader_text("float x = 1;\n\n/*PRT\nPrtReceiver0 SHOrder(3)\n", file=FILE)
    err = info.value
    assert (err.line, err.column) == (3, 1)
    assert "unterminated PRT header block" in err.message and FILE in str(err)


def test_marker_must_be_alone_on_its_line():
    with pytest.raises(HeaderError) as info:
        parse_shader_text("\n  /*PRT PrtReceiver0 */\n", file=FILE)
    assert (info.value.line, info.value.column) == (2, 3)
    assert "alone on its line" in info.value.message


def test_second_header_block():
    with pytest.raises(HeaderError) as info:
        parse_shader_text("/*PRT\nPrtReceiver0\n*/\n/*PRT\nPrtReceiver1\n*/\n", file=FILE)
    assert (info.value.line, info.value.column) == (4, 1)
    assert "first is at line 1" in info.value.message


def test_material_index_limit():
    assert MAX_PRT_MATERIALS == 16
    assert parse_shader_text(shader("PrtReceiver15")).indices() == (15,)


# --- Supported and ignored options -------------------------------------------------------------


def test_every_option_the_talk_names_is_implemented():
    # the talk's options, each with a value, BindFrame by number and by name: none may stop a
    # bake with "not supported yet"
    for options in (
        "SHOrder(6) Rays(2048) Bounces(3) SSS(1) Spectral(1)",
        "HighQualityCPCA(1) PCAWeightVectors(7) PCAClusters(4)",
        "BindFrame(1)",
        'BindFrame("walk")',
        'TexTargets("tA") Dilation(2)',
    ):
        m = receiver(options)
        assert unsupported_features(m) == [], options
        check_supported(m)


def test_a_not_supported_yet_row_stops_the_bake_located(monkeypatch):
    # the mechanism future options use while they are parsed but not built yet
    from sushi_prt.config import header as header_module

    row = header_module._Unsupported("Bounces", "bounces are switched off for this test")
    monkeypatch.setattr(header_module, "_NOT_SUPPORTED_YET", (row,))
    m = receiver("Bounces(2) PCAClusters(4)")
    assert unsupported_features(m) == ["Bounces(2): bounces are switched off for this test"], (
        unsupported_features(m)
    )
    with pytest.raises(NotSupportedYetError, match=rf"<string>:{HEADER_LINE}: PrtReceiver0"):
        check_supported(m)


@pytest.mark.parametrize(
    "options",
    [
        "",
        "SHOrder(6) Rays(2048) Bounces(1) SSS(0) Spectral(1)",
        "Bounces(3)",
        "DiffuseCoef(0.5)",
        "DiffuseCoef(VertexColor)",
        "Refraction(1.5) ScatteringCoef(1) AbsorptionCoef(1)",
        "SSS(1) ScatteringCoef(2.19, 2.62, 3.0) AbsorbtionCoef(0.0021, 0.0041, 0.0071)",
        "SSS(1) SSSMaterial(marble)",
        'SSS(1) SSSMaterial("Skin1") Refraction(1.4)',
        "HighQualityCPCA(1) PCAWeightVectors(7) PCAClusters(1)",  # CPCA: sushi_prt.runtime.cpca
        "BindFrame(3)",  # posing: sushi_prt.baking.resolve.posed_object
    ],
)
def test_supported_materials(options):
    m = receiver(options)
    assert unsupported_features(m) == []
    check_supported(m)


def test_a_blocker_takes_a_named_bind_frame():
    (blocker,) = parse_shader_text(shader('PrtBlocker1 BindFrame("rest")'))
    assert blocker.bind_frame == "rest"
    assert unsupported_features(blocker) == []


def test_ignored_options_without_sss():
    m = receiver(
        "Refraction(1.5) ScatteringCoef(1.19, 1.62, 2.0) AbsorbtionCoef(0.5) SSSMaterial(apple)"
    )
    assert ignored_options(m) == [
        "Refraction(1.5): has no effect without SSS(1)",
        "ScatteringCoef(1.19, 1.62, 2.0): has no effect without SSS(1)",
        "AbsorptionCoef(0.5, 0.5, 0.5): has no effect without SSS(1)",
        'SSSMaterial("apple"): has no effect without SSS(1)',
    ]
    assert ignored_options(dataclasses.replace(m, sss=True)) == []
    assert ignored_options(receiver("")) == []


def test_sss_material_by_name():
    assert receiver("SSS(1) SSSMaterial(Marble)").sss_material == "marble"
    assert receiver('SSS(1) SSSMaterial("ketchup")').sss_material == "ketchup"
    with pytest.raises(HeaderError) as info:
        receiver("SSS(1) SSSMaterial(marbel)")
    err = info.value
    assert err.field == "SSSMaterial" and err.suggestion == "marble", err
    assert "unknown material 'marbel'" in str(err) and err.line == HEADER_LINE
    with pytest.raises(HeaderError, match="not a material name"):
        receiver("SSS(1) SSSMaterial(1.5)")
    with pytest.raises(HeaderError, match="receivers only"):
        parse_shader_text(shader("PrtBlocker0 SSSMaterial(marble)"))


def test_sss_model_by_name():
    assert receiver("SSS(1)").sss_model == "dipole"
    assert receiver("SSS(1) SSSModel(Walk)").sss_model == "walk"
    assert receiver('SSS(1) SSSModel("tabulated")').sss_model == "tabulated"
    with pytest.raises(HeaderError) as info:
        receiver("SSS(1) SSSModel(wlak)")
    err = info.value
    assert err.field == "SSSModel" and err.suggestion == "walk", err
    assert "unknown subsurface model 'wlak'" in str(err) and err.line == HEADER_LINE
    with pytest.raises(HeaderError, match="not a model name"):
        receiver("SSS(1) SSSModel(2)")
    assert ignored_options(receiver("SSSModel(walk)")) == [
        'SSSModel("walk"): has no effect without SSS(1)'
    ]
