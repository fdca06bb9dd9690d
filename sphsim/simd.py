"""The one hand-vectorised loop: the neighbour search's test of a run of candidates.

A row of cells along x is one contiguous range of the sorted particles
(grid.scan_point), so its candidates' coordinates are contiguous in each row of
`pos`: sixteen of them load as one vector per axis, with no gathers. The
distances are computed in the scalar loop's order (dy dy, then dx dx and dz dz
added by fused multiply-adds), so a pair falls on the same side of the cutoff
as there, and the candidates within it are packed in order (AVX-512 compress)
into the row: the lists are the scalar loop's, entry for entry.

numba cannot express this (the packing carries the count from lane to lane), so
it is written in LLVM IR through numba's @intrinsic. It needs AVX-512 (F); on
other CPUs AVAILABLE is False and the search uses the scalar loop alone.
(Gathers, the way to vectorise the density and force passes over their
neighbour lists, measured slower than scalar loads on this project's CPU:
benchmarks/PERF_LOG.md.)
"""

from __future__ import annotations

from llvmlite import binding as llvm
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

LANES = 16


def _host_has_avx512() -> bool:
    try:
        return bool(llvm.get_host_cpu_features().get("avx512f"))
    except Exception:  # noqa: BLE001 - no feature list: take the portable path
        return False


AVAILABLE = _host_has_avx512()

_i1, _i16, _i32, _i64 = ir.IntType(1), ir.IntType(16), ir.IntType(32), ir.IntType(64)


def _splat(builder, value, vtype):
    v = builder.insert_element(ir.Constant(vtype, ir.Undefined), value, ir.Constant(_i32, 0))
    return builder.shuffle_vector(v, v, ir.Constant(ir.VectorType(_i32, LANES), [0] * LANES))


def _declare(module, name, ret, args):
    try:
        return module.get_global(name)
    except KeyError:
        return ir.Function(module, ir.FunctionType(ret, args), name=name)


def _scan16_codegen(dim):
    def codegen(context, builder, signature, args):
        if not AVAILABLE:
            # never called there (the search's VEC is False), but compiled all the same
            # (scan_point takes VEC as an argument): no x86-only intrinsic in the code,
            # which would not compile on another CPU
            return ir.Constant(_i64, 0)
        pos_t, nbr_t = signature.args[0], signature.args[7]
        posa = context.make_array(pos_t)(context, builder, args[0])
        nba = context.make_array(nbr_t)(context, builder, args[7])
        j, e, px, py, pz, hc2 = args[1:7]
        at, tag = args[8], args[9]
        ft = context.get_value_type(pos_t.dtype)
        size = context.get_abi_sizeof(ft)
        name = "f32" if size == 4 else "f64"
        vf = ir.VectorType(ft, LANES)
        vi = ir.VectorType(_i32, LANES)
        vb = ir.VectorType(_i1, LANES)
        module = builder.module
        lanes = ir.Constant(vi, list(range(LANES)))
        # the lanes before e (a run's last block is partial)
        left = builder.trunc(builder.sub(e, j), _i32)
        live = builder.icmp_signed("<", lanes, _splat(builder, left, vi))
        stride = cgutils.unpack_tuple(builder, posa.strides)[0]
        base = builder.ptrtoint(posa.data, _i64)
        load = _declare(module, f"llvm.masked.load.v16{name}.p0", vf,
                        [ir.PointerType(ft), _i32, vb, vf])
        fma = _declare(module, f"llvm.fma.v16{name}", vf, [vf, vf, vf])
        zero = ir.Constant(vf, [0.0] * LANES)

        def axis(a, p):
            addr = builder.add(base, builder.add(builder.mul(ir.Constant(_i64, a), stride),
                                                 builder.mul(j, ir.Constant(_i64, size))))
            x = builder.call(load, [builder.inttoptr(addr, ir.PointerType(ft)),
                                    ir.Constant(_i32, size), live, zero])
            return builder.fsub(_splat(builder, p, vf), x)

        dx = axis(0, px)
        dy = axis(1, py)
        r2 = builder.call(fma, [dx, dx, builder.fmul(dy, dy)])
        if dim == 3:
            dz = axis(2, pz)
            r2 = builder.call(fma, [dz, dz, r2])
        inside = builder.and_(builder.fcmp_ordered("<", r2, _splat(builder, hc2, vf)), live)
        ids = builder.or_(builder.add(_splat(builder, builder.trunc(j, _i32), vi), lanes),
                          _splat(builder, builder.trunc(tag, _i32), vi))
        compress = _declare(module, "llvm.x86.avx512.mask.compress.v16i32", vi, [vi, vi, vb])
        packed = builder.call(compress, [ids, ir.Constant(vi, ir.Undefined), inside])
        addr = builder.add(builder.ptrtoint(nba.data, _i64), builder.mul(at, ir.Constant(_i64, 4)))
        store = builder.store(packed, builder.inttoptr(addr, ir.PointerType(vi)))
        store.align = 4
        count = builder.call(_declare(module, "llvm.ctpop.i16", _i16, [_i16]),
                             [builder.bitcast(inside, _i16)])
        return builder.zext(count, _i64)

    return codegen


def _scan16(dim):
    def typer(typingctx, pos, j, e, px, py, pz, hc2, nbr, at, tag):
        sig = types.int64(pos, types.uint64, types.uint64, px, py, pz, hc2, nbr, types.uint64,
                          types.int64)
        return sig, _scan16_codegen(dim)

    typer.__name__ = f"scan16_{dim}d"
    return intrinsic(typer)


# scan16_Nd(pos, j, e, px, py, pz, hc2, nbr, at, tag) -> count: of the candidates
# j .. min(j + 16, e) - 1, those closer than sqrt(hc2) to (px, py[, pz]) go, as j | tag and
# in order, to nbr[at:]; 16 entries are always written there (the caller leaves room).
scan16_2d = _scan16(2)
scan16_3d = _scan16(3)
