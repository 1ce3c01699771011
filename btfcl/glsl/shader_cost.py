"""Per-fragment cost of a model's GLSL runtime, counted in its compiled SPIR-V (the paper's
Table 3: texture fetches and arithmetic operations, fixed and per light).

A counting shader evaluates the model for one and for two lights, each light a separate
fragment input so that nothing is shared between them. It is compiled by
``glslangValidator`` (Vulkan GLSL 450) with the model's sizes (lobes, components, views,
lights, texture size) as constants and every loop marked ``[[unroll]]``, then optimised by
``spirv-opt -O`` (inlining, constant folding, full unrolling, dead-code and redundancy
elimination), repeated until no loop is left. In the optimised module every image sample,
fetch or gather counts as one TEX and every arithmetic, comparison, logic, conversion or
extended (``GLSL.std.450``) instruction as one ALU, vectors counting once; loads, stores,
swizzles, composites and control flow are free. Both sides of every branch count (the cost
when no interpolation weight is zero). A direction lookup counts its cell's first candidate
triangle (``BTF_FIRST_CANDIDATE_ONLY``), the one a query inside the hull usually stops at;
each further candidate a query tests adds 3 TEX and its barycentric test. Fixed cost =
cost(1 light) - per light; per light = cost(2 lights) - cost(1 light).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from btfcl.core.errors import BtfclError
from btfcl.glsl.source import defines, model_call, samplers, scalars, snippets

TEX_OPCODES = re.compile(r"^OpImage(Sparse)?(Sample\w*|Fetch|Gather|DrefGather|Read)$")
ALU_OPCODES = re.compile(
    r"^Op(([FISU](Add|Sub|Mul|Div|Mod|Rem|Negate))|"
    r"((FOrd|FUnord|I|S|U)(Equal|NotEqual|LessThan|GreaterThan|LessThanEqual|"
    r"GreaterThanEqual))|Logical\w+|Bitwise\w+|ShiftRight\w+|ShiftLeftLogical|Not|Select|Dot|"
    r"VectorTimesScalar|MatrixTimesScalar|VectorTimesMatrix|MatrixTimesVector|"
    r"MatrixTimesMatrix|OuterProduct|ExtInst|Convert\w+|IsNan|IsInf|Any|All|BitField\w+|"
    r"BitCount|BitReverse)$")
OPTIMISER_PASSES = 4
TOOLS = ("glslangValidator", "spirv-opt", "spirv-dis")


@dataclass(frozen=True)
class ShaderCost:
    """Per-fragment TEX and ALU counts of one model: fixed, and added by each light."""

    fixed_tex: int
    fixed_alu: int
    per_light_tex: int
    per_light_alu: int

    def tex(self, lights: int = 1) -> int:
        return self.fixed_tex + lights * self.per_light_tex

    def alu(self, lights: int = 1) -> int:
        return self.fixed_alu + lights * self.per_light_alu

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def _constant(scalar, manifest: dict) -> str:
    """A size argument as a GLSL constant declaration, its value from the manifest."""
    value = scalar.value(manifest)
    literal = f"ivec2({value[0]}, {value[1]})" if isinstance(value, tuple) else str(value)
    return f"const {scalar.glsl_type} btf_{scalar.name} = {literal};"


def counting_source(manifest: dict, lights: int) -> str:
    """Vulkan GLSL 450 fragment shader summing the model over ``lights`` lights, with
    constant sizes and unrolled loops."""
    code = snippets(manifest["model"]).replace("for (", "[[unroll]] for (")
    lines = ["#version 450", "#extension GL_EXT_control_flow_attributes : require",
             "#define BTF_FIRST_CANDIDATE_ONLY", defines(manifest), code]
    lines += [s.declaration(f"layout(set = 0, binding = {binding}) ")
              for binding, s in enumerate(samplers(manifest))]
    lines += [_constant(s, manifest) for s in scalars(manifest)]
    lines.append("layout(location = 0) in vec3 btf_view;")
    lines += [f"layout(location = {1 + i}) in vec3 btf_light{i};" for i in range(lights)]
    lines += ["layout(location = 0) out vec4 btf_color;", "void main() {",
              "    vec2 uv = gl_FragCoord.xy / vec2(btf_size);", "    vec3 c = vec3(0.0);"]
    lines += [f"    c += {model_call(manifest, 'btf_', light=f'btf_light{i}')};"
              for i in range(lights)]
    lines += ["    btf_color = vec4(c, 1.0);", "}", ""]
    return "\n".join(lines)


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        raise BtfclError(f"{name} is not installed; shader costs need glslangValidator and "
                         "SPIRV-Tools (Debian: glslang-tools spirv-tools)")
    return path


def _run(command: list[str], what: str) -> str:
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode:
        raise BtfclError(f"{what} failed: {(done.stdout + done.stderr).strip()[-2000:]}")
    return done.stdout


def count_operations(disassembly: str) -> tuple[int, int]:
    """(TEX, ALU) instructions in a SPIR-V disassembly (``spirv-dis`` text)."""
    tex = alu = 0
    for line in disassembly.splitlines():
        words = line.split()
        if not words or words[0].startswith(";"):
            continue
        opcode = words[2] if len(words) > 2 and words[1] == "=" else words[0]
        tex += bool(TEX_OPCODES.match(opcode))
        alu += bool(ALU_OPCODES.match(opcode))
    return tex, alu


def _compiled_counts(source: str) -> tuple[int, int]:
    glslang, optimiser, disassembler = (_tool(name) for name in TOOLS)
    with tempfile.TemporaryDirectory() as scratch:
        shader = Path(scratch) / "cost.frag"
        shader.write_text(source)
        module = Path(scratch) / "cost.spv"
        _run([glslang, "-V", str(shader), "-o", str(module)], "glslangValidator")
        # one -O pass unrolls the innermost loops only; repeat until no loop is left
        for _ in range(OPTIMISER_PASSES):
            _run([optimiser, "-O", str(module), "-o", str(module)], "spirv-opt")
            disassembly = _run([disassembler, str(module)], "spirv-dis")
            if "OpLoopMerge" not in disassembly:
                return count_operations(disassembly)
    raise BtfclError(f"spirv-opt left loops in the counting shader after {OPTIMISER_PASSES} "
                     "passes; its operation counts would be too low")


def shader_cost(manifest: dict) -> ShaderCost:
    """TEX and ALU operations per fragment of the model a manifest describes."""
    one = _compiled_counts(counting_source(manifest, 1))
    two = _compiled_counts(counting_source(manifest, 2))
    per_light = (two[0] - one[0], two[1] - one[1])
    return ShaderCost(one[0] - per_light[0], one[1] - per_light[1], *per_light)
