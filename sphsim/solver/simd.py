"""The hand-vectorised loops: the neighbour search's test of a run of candidates, the
list density and the force pass over a row's real neighbours.

Search. A row of cells along x is one contiguous range of the sorted particles
(grid.scan_open), so its candidates' coordinates are contiguous in each row of
`pos`: sixteen of them load as one vector per axis, with no gathers. The
distances are computed in the scalar loop's order (dy dy, then dx dx and dz dz
added by fused multiply-adds), so a pair falls on the same side of the cutoff
as there, and the candidates within it are packed in order (AVX-512 compress)
into the row: the lists are the scalar loop's, entry for entry. It needs
AVX-512 (F); on other CPUs AVAILABLE is False and the search uses the scalar
loop alone.

Forces. Eight neighbours (or wall ghosts) at a time: each one's packed row
(layout.PACK = 8 slots) loads as one vector and the eight are transposed
(shuffles, no gathers: gathers measured slower than scalar loads on the AMD machine of
benchmarks/PERF_LOG.md), the pair terms are computed in vectors, and each lane's
term is subtracted from its neighbour's 4-slot acceleration row. One call runs the
whole segment (the loop is in the IR): the sums stay in vectors from block to block
and the splatted constants are set up once, and each lane's j is loaded as a scalar
rather than extracted from the vector of entries (the extracts crowded the shuffle
port the transpose needs): 0.81x of one call per block (benchmarks/PERF_LOG.md #33).
Generic LLVM vector code (no x86-only intrinsic), so every CPU runs it; the scalar
loop pays each pair's chain of arithmetic in turn (about 31 cycles per pair on a
2.0 GHz Skylake).

List density. Eight entries at a time: each neighbour's position is the first four
slots of its packed row (x y z and one more), loaded as one 128-bit vector, the eight
transposed into x, y and z vectors (shuffles, no gathers: gathers of the positions
measured slower than the scalar loop, benchmarks/PERF_LOG.md); Wendland C2's kernel in
vectors; each lane's term added to rho[j] in a block that has any entry within h. The
entries within h are returned as bits, so the caller reorders a row (those within h
first, for the force pass) only where one has come after one beyond h.

numba cannot express these (the packing carries the count from lane to lane;
numba has no vector types), so they are written in LLVM IR through numba's
@intrinsic.
"""

from __future__ import annotations

from llvmlite import binding as llvm
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from .layout import ACC_SLOTS, PACK  # the packed rows and acceleration rows these blocks read

LANES = 16


def _host_has_avx512() -> bool:
    try:
        return bool(llvm.get_host_cpu_features().get("avx512f"))
    except Exception:  # noqa: BLE001 - no feature list: take the portable path
        return False


AVAILABLE = _host_has_avx512()

_i1, _i16, _i32, _i64 = ir.IntType(1), ir.IntType(16), ir.IntType(32), ir.IntType(64)


def _shuffle(builder, a, b, mask):
    """Lanes of a, then b, picked by the constant mask (its length: the result's)."""
    return builder.shuffle_vector(a, b, ir.Constant(ir.VectorType(_i32, len(mask)), mask))


def _splat(builder, value, vtype):
    """value in every lane of a vtype vector."""
    v = builder.insert_element(ir.Constant(vtype, ir.Undefined), value, ir.Constant(_i32, 0))
    return _shuffle(builder, v, v, [0] * vtype.count)


def _declare(module, name, ret, args):
    try:
        return module.get_global(name)
    except KeyError:
        return ir.Function(module, ir.FunctionType(ret, args), name=name)


def _vector_types(context, dtype, lanes):
    """The element type, its size in bytes, its name in LLVM's intrinsics (f32, f64), and
    the vector types of `lanes` floats, int32 and bools."""
    ft = context.get_value_type(dtype)
    size = context.get_abi_sizeof(ft)
    return (ft, size, "f32" if size == 4 else "f64", ir.VectorType(ft, lanes),
            ir.VectorType(_i32, lanes), ir.VectorType(_i1, lanes))


def _scan16_codegen(dim):
    def codegen(context, builder, signature, args):
        if not AVAILABLE:
            # never called there (the search's VEC is False), but compiled all the same
            # (scan_open takes VEC as an argument): no x86-only intrinsic in the code,
            # which would not compile on another CPU
            return ir.Constant(_i64, 0)
        pos_t, nbr_t = signature.args[0], signature.args[7]
        posa = context.make_array(pos_t)(context, builder, args[0])
        nba = context.make_array(nbr_t)(context, builder, args[7])
        j, e, px, py, pz, hc2 = args[1:7]
        at, tag = args[8], args[9]
        ft, size, name, vf, vi, vb = _vector_types(context, pos_t.dtype, LANES)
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


# ---------------------------------------------------------------------------
# the force pass's real neighbours, eight at a time

F8 = 8  # lanes of the force block: one packed row per lane
_LO, _HI = [0, 8, 1, 9, 4, 12, 5, 13], [2, 10, 3, 11, 6, 14, 7, 15]
_A, _B = [0, 1, 8, 9, 4, 5, 12, 13], [2, 3, 10, 11, 6, 7, 14, 15]
_L, _H = [0, 1, 2, 3, 8, 9, 10, 11], [4, 5, 6, 7, 12, 13, 14, 15]


def _bases(context, builder, signature, args):
    """The data addresses (as i64) of the first three arguments, arrays."""
    return [builder.ptrtoint(context.make_array(t)(context, builder, a).data, _i64)
            for t, a in zip(signature.args[:3], args[:3])]


def _hsum8(builder, v):
    """The sum of an 8-lane vector's lanes as a fixed tree: halves, then quarters, then
    pairs (the same order whatever the thread count or the block count)."""
    def half(v, k):
        return builder.fadd(_shuffle(builder, v, v, list(range(k))),
                            _shuffle(builder, v, v, list(range(k, 2 * k))))
    v = half(half(v, 4), 2)
    return builder.fadd(builder.extract_element(v, ir.Constant(_i32, 0)),
                        builder.extract_element(v, ir.Constant(_i32, 1)))


def _entries(builder, nbase, row, live, vi, vb):
    """The entries nbr[row:row + 8] as one vector (masked: the dead lanes 0)."""
    eload = _declare(builder.module, "llvm.masked.load.v8i32.p0", vi,
                     [ir.PointerType(vi), _i32, vb, vi])
    eaddr = builder.add(nbase, builder.mul(row, ir.Constant(_i64, 4)))
    return builder.call(eload, [builder.inttoptr(eaddr, ir.PointerType(vi)), ir.Constant(_i32, 4),
                                live, ir.Constant(vi, [0] * vi.count)])


def _lane_rows(builder, nbase, pkbase, row, left, jm32, vtype, rowbytes, align):
    """Each lane's entry nbr[row + lane] as a scalar load (not extracted from a vector:
    the extracts crowd the shuffle port the transposes need; a dead lane, lane >= left,
    takes lane 0's entry), and the first vtype.count slots of its j's packed row as one
    load: (rows, js)."""
    rows, js = [], []
    for lane in range(F8):
        li = ir.Constant(_i64, lane)
        idx = builder.select(builder.icmp_unsigned("<", li, left), builder.add(row, li), row)
        ep = builder.inttoptr(builder.add(nbase, builder.mul(idx, ir.Constant(_i64, 4))),
                              ir.PointerType(_i32))
        el = builder.load(ep)
        el.align = 4
        jl = builder.zext(builder.and_(el, jm32), _i64)
        js.append(jl)
        addr = builder.add(pkbase, builder.mul(jl, ir.Constant(_i64, rowbytes)))
        ld = builder.load(builder.inttoptr(addr, ir.PointerType(vtype)))
        ld.align = align
        rows.append(ld)
    return rows, js


def _walls_on(builder, ent, jmask, vi):
    """Per axis, the lanes whose entry's S bits (ent >> JBITS) hold that axis: the lanes
    of a wall-ghost block to mirror (grid.mirror_point)."""
    sbit = builder.add(jmask, ir.Constant(_i64, 1))
    ons = []
    for a in range(3):
        bit = _splat(builder, builder.trunc(builder.shl(sbit, ir.Constant(_i64, a)), _i32), vi)
        ons.append(builder.icmp_unsigned("!=", builder.and_(ent, bit),
                                         ir.Constant(vi, [0] * vi.count)))
    return ons


def _mirrored(builder, on, x, w):
    """x mirrored across the wall at w in the lanes of on."""
    W = _splat(builder, w, x.type)
    return builder.select(on, builder.fsub(builder.fadd(W, W), x), x)


def _transpose8(builder, rows):
    """rows[l][f] -> out[f][l] for eight 8-lane vectors (unpack, shuffle, 128-bit blend:
    the textbook 8x8 transpose)."""
    def shuf(a, b, mask):
        return _shuffle(builder, a, b, mask)
    t = []
    for p in range(4):
        t += [shuf(rows[2 * p], rows[2 * p + 1], _LO), shuf(rows[2 * p], rows[2 * p + 1], _HI)]
    s = [shuf(t[0], t[2], _A), shuf(t[0], t[2], _B), shuf(t[1], t[3], _A), shuf(t[1], t[3], _B),
         shuf(t[4], t[6], _A), shuf(t[4], t[6], _B), shuf(t[5], t[7], _A), shuf(t[5], t[7], _B)]
    out = [None] * F8
    for f in range(4):
        out[f] = shuf(s[f], s[f + 4], _L)
        out[f + 4] = shuf(s[f], s[f + 4], _H)
    return out


FORCE8_CONSTANTS = 12  # m, eps, h, cl, ih, one, gw4, tiny, tiny2, ava, avb, aveta2 (forces.py)


def force8_terms(terms: str) -> dict:
    """The terms of a force block, from its literal: words among "var" (the variational
    pressure force: pi and the packed rows' pressure slot hold p / rho^2, and the pressure
    term is m (pi + pj) gradW; else m (pi + pj) / (rho_i rho_j) gradW), "mueller" (Mueller's
    viscosity), "av" (Monaghan's artificial viscosity), "free" or "noslip" (wall-ghost
    entries: j mirrored, its velocity too)."""
    words = set(terms.split())
    unknown = words - {"var", "mueller", "av", "free", "noslip"}
    if unknown:
        raise ValueError(f"force8_3d: unknown terms {sorted(unknown)}")
    ghost = "noslip" if "noslip" in words else ("free" if "free" in words else None)
    return dict(variational="var" in words, viscous="mueller" in words, artificial="av" in words,
                ghost=ghost)


def _force8(context, builder, signature, args, viscous, ghost, variational, artificial):
    pkbase, accbase, nbase = _bases(context, builder, signature, args)
    pk_t = signature.args[0]
    at, cnt, i = args[3], args[4], args[5]
    xi, yi, zi, vxi, vyi, vzi, pi, rinvi = args[6:14]
    consts = cgutils.unpack_tuple(builder, args[14])
    m, eps, h, cl, ih, one, gw4, tiny, tiny2, ava, avb, aveta2 = consts
    walls = cgutils.unpack_tuple(builder, args[15])
    jmask = args[16]
    ft, size, name, vf, vi, vb = _vector_types(context, pk_t.dtype, F8)
    module = builder.module

    def splat(v, vt=vf):
        return _splat(builder, v, vt)

    def shuf(a, b, mask):
        return _shuffle(builder, a, b, mask)

    lanes = ir.Constant(vi, list(range(F8)))
    zero = ir.Constant(vf, [0.0] * F8)
    fma = _declare(module, f"llvm.fma.v8{name}", vf, [vf, vf, vf])
    sqrt = _declare(module, f"llvm.sqrt.v8{name}", vf, [vf])
    jm32 = builder.trunc(jmask, _i32)
    # loop-invariant splats
    XI, YI, ZI, VXI, VYI, VZI = (splat(v) for v in (xi, yi, zi, vxi, vyi, vzi))
    PI, RINVI, M, EPS, H, CL, IH, ONE, GW4 = (splat(v) for v in (pi, rinvi, m, eps, h, cl, ih,
                                                                  one, gw4))
    TINY, TINY2 = splat(tiny), splat(tiny2)
    AVA, AVB, AVETA2 = splat(ava), splat(avb), splat(aveta2)
    NTINY = builder.fsub(zero, TINY)
    I32 = splat(builder.trunc(i, _i32), vi)
    c8 = ir.Constant(_i64, F8)
    entry = builder.block
    loop = builder.append_basic_block("force8.loop")
    done = builder.append_basic_block("force8.done")
    builder.branch(loop)
    builder.position_at_end(loop)
    k = builder.phi(_i64)
    sums = [builder.phi(vf) for _ in range(3)]
    k.add_incoming(ir.Constant(_i64, 0), entry)
    for s_ in sums:
        s_.add_incoming(zero, entry)
    left = builder.sub(cnt, k)
    left = builder.select(builder.icmp_unsigned("<", left, c8), left, c8)
    live = builder.icmp_signed("<", lanes, splat(builder.trunc(left, _i32), vi))
    row = builder.add(at, k)
    ent = _entries(builder, nbase, row, live, vi, vb)
    j = builder.and_(ent, splat(jm32, vi))
    rows, js = _lane_rows(builder, nbase, pkbase, row, left, jm32, vf, PACK * size, size)
    xj, yj, zj, vxj, vyj, vzj, pj, rinvj = _transpose8(builder, rows)
    if ghost:  # j mirrored across the walls in the entry's S bits (grid.mirror_point)
        xyz, vel = [xj, yj, zj], [vxj, vyj, vzj]
        for a, (on, w) in enumerate(zip(_walls_on(builder, ent, jmask, vi), walls)):
            xyz[a] = _mirrored(builder, on, xyz[a], w)
            if ghost == "noslip":  # the whole velocity reversed
                vel[a] = builder.fsub(zero, vel[a])
            else:  # free slip: the normal components
                vel[a] = builder.select(on, builder.fsub(zero, vel[a]), vel[a])
        xj, yj, zj = xyz
        vxj, vyj, vzj = vel
    dx = builder.fsub(XI, xj)
    dy = builder.fsub(YI, yj)
    dz = builder.fsub(ZI, zj)
    r2 = builder.call(fma, [dz, dz, builder.call(fma, [dx, dx, builder.fmul(dy, dy)])])
    inv = builder.fmul(RINVI, rinvj)
    # coincident particles (r^2 <= tiny^2): a tiny separation along x, sign by index
    far = builder.fcmp_ordered(">", r2, TINY2)
    above = builder.icmp_unsigned(">", I32, j)
    sx = builder.select(above, TINY, NTINY)
    dx = builder.select(far, dx, sx)
    dy = builder.select(far, dy, zero)
    dz = builder.select(far, dz, zero)
    r = builder.select(far, builder.call(sqrt, [r2]), TINY)
    # pressure: Wendland C2's gradient over r, 20 C (1 - q)^3 / h^2 (forces.grad_over_r)
    q = builder.fmul(r, IH)
    q = builder.select(builder.fcmp_ordered("<", q, ONE), q, ONE)
    d = builder.fsub(ONE, q)
    g = builder.fmul(builder.fmul(builder.fmul(GW4, d), d), d)
    if variational:  # pi and pj: p / rho^2 (forces.force_segment)
        f = builder.fmul(builder.fmul(M, builder.fadd(PI, pj)), g)
    else:
        f = builder.fmul(builder.fmul(builder.fmul(M, builder.fadd(PI, pj)), inv), g)
    if artificial:  # Monaghan's: m Pi_ij gradW, for approaching pairs (forces.force_segment)
        vr = builder.fmul(builder.fsub(VXI, vxj), dx)
        vr = builder.call(fma, [builder.fsub(VYI, vyj), dy, vr])
        vr = builder.call(fma, [builder.fsub(VZI, vzj), dz, vr])
        mu = builder.fdiv(vr, builder.fadd(builder.fmul(r, r), AVETA2))
        pij = builder.fmul(builder.fsub(builder.fmul(AVB, mu), AVA), mu)
        pij = builder.fmul(pij, builder.fadd(RINVI, rinvj))
        pij = builder.select(builder.fcmp_ordered("<", vr, zero), pij, zero)
        f = builder.call(fma, [builder.fmul(M, pij), g, f])
    tx = builder.fmul(f, dx)
    ty = builder.fmul(f, dy)
    tz = builder.fmul(f, dz)
    if viscous:  # Mueller's viscosity: eps m / (rho_i rho_j) lap W v_ij
        fv = builder.fmul(builder.fmul(builder.fmul(EPS, M), inv),
                          builder.fmul(CL, builder.fsub(H, r)))
        tx = builder.call(fma, [fv, builder.fsub(vxj, VXI), tx])
        ty = builder.call(fma, [fv, builder.fsub(vyj, VYI), ty])
        tz = builder.call(fma, [fv, builder.fsub(vzj, VZI), tz])
    tx = builder.select(live, tx, zero)
    ty = builder.select(live, ty, zero)
    tz = builder.select(live, tz, zero)
    # each lane's term subtracted from its j, lane by lane (a j appears once per row): the
    # terms transposed into rows (tx, ty, tz, 0), each subtracted from j's 4-slot row
    # (layout.acc_width) as one load and one store (same size and place as the last
    # store there: forwarded; a 3-slot masked one was not, and stalled)
    u0, u1 = shuf(tx, ty, _LO), shuf(tx, ty, _HI)
    w0, w1 = shuf(tz, zero, _LO), shuf(tz, zero, _HI)
    trows = [shuf(u0, w0, [0, 1, 8, 9]), shuf(u0, w0, [2, 3, 10, 11]),
             shuf(u1, w1, [0, 1, 8, 9]), shuf(u1, w1, [2, 3, 10, 11]),
             shuf(u0, w0, [4, 5, 12, 13]), shuf(u0, w0, [6, 7, 14, 15]),
             shuf(u1, w1, [4, 5, 12, 13]), shuf(u1, w1, [6, 7, 14, 15])]
    v4 = ir.VectorType(ft, ACC_SLOTS)
    rowbytes = ir.Constant(_i64, ACC_SLOTS * size)
    for jl, t in zip(js, trows if not ghost else []):  # (a ghost's term: its particle's only)
        p = builder.inttoptr(builder.add(accbase, builder.mul(jl, rowbytes)), ir.PointerType(v4))
        old = builder.load(p)
        old.align = size
        st = builder.store(builder.fsub(old, t), p)
        st.align = size
    new = [builder.fadd(s_, t) for s_, t in zip(sums, (tx, ty, tz))]
    kn = builder.add(k, c8)
    k.add_incoming(kn, builder.block)
    for s_, v in zip(sums, new):
        s_.add_incoming(v, builder.block)
    builder.cbranch(builder.icmp_unsigned("<", kn, cnt), loop, done)
    builder.position_at_end(done)

    return context.make_tuple(builder, signature.return_type, [_hsum8(builder, v) for v in new])


@intrinsic
def force8_3d(typingctx, pk, acc, nbr, at, cnt, i, xi, yi, zi, vxi, vyi, vzi, pi, rinvi, consts,
              walls, jmask, terms):
    """(pk, acc, nbr, at, cnt, i, xi, yi, zi, vxi, vyi, vzi, pi, rinvi, consts, walls, jmask,
    terms) -> (ax, ay, az): the pair accelerations of particle i from the entries
    nbr[at:at + cnt] (cnt >= 1) of its row, in 3D with Wendland C2's gradient, in blocks of
    eight (a loop inside the intrinsic). consts: FORCE8_CONSTANTS numbers (forces.py), walls:
    (wx, wy, wz), terms: a literal string (force8_terms) fixed where it is called. Each lane's
    row of the flat packed rows pk (layout.PACK = 8 slots: x y z vx vy vz p 1/rho) is loaded
    as one vector and the eight transposed; each term is subtracted from acc[4 j:4 j + 3]
    (not for wall ghosts, whose force is their particle's only); returns the terms' sum:
    lane by lane over the blocks, then a fixed tree over the lanes. The arithmetic is
    forces.force_segment's, lane for lane; the lanes past cnt add nothing (they read lane
    0's entry again)."""
    if not isinstance(terms, types.StringLiteral):
        return None  # (numba then types the call again with the literal)
    t = force8_terms(terms.literal_value)
    ft = pk.dtype
    sig = types.UniTuple(ft, 3)(pk, acc, nbr, types.uint64, types.uint64, types.int64,
                               *([ft] * 8), types.UniTuple(ft, FORCE8_CONSTANTS),
                               types.UniTuple(ft, 3), types.int64, terms)

    def codegen(context, builder, signature, args):
        return _force8(context, builder, signature, args, t["viscous"], t["ghost"],
                       t["variational"], t["artificial"])

    return sig, codegen


# ---------------------------------------------------------------------------
# the list density's real neighbours, eight at a time

D8 = 8  # lanes of the density block
D8_MAX_ROW = 64  # the longest segment it takes (one bit per entry in a 64-bit word)


def _density8_codegen(ghost):
    def codegen(context, builder, signature, args):
        return _density8(context, builder, signature, args, ghost)
    return codegen


def _density8(context, builder, signature, args, ghost):
    pkbase, rbase, nbase = _bases(context, builder, signature, args)
    pk_t = signature.args[0]
    at, cnt = args[3], args[4]
    xi, yi, zi, h2, ih2, one, four = args[5:12]
    jmask = args[12]
    ft, size, name, vf, vi, vb = _vector_types(context, pk_t.dtype, D8)
    v4 = ir.VectorType(ft, 4)
    module = builder.module

    def splat(v, vt=vf):
        return _splat(builder, v, vt)

    def shuf(a, b, mask):
        return _shuffle(builder, a, b, mask)

    lanes = ir.Constant(vi, list(range(D8)))
    zero = ir.Constant(vf, [0.0] * D8)
    fma = _declare(module, f"llvm.fma.v8{name}", vf, [vf, vf, vf])
    sqrt = _declare(module, f"llvm.sqrt.v8{name}", vf, [vf])
    jm32 = builder.trunc(jmask, _i32)
    XI, YI, ZI, H2, IH2, ONE, FOUR = (splat(v) for v in (xi, yi, zi, h2, ih2, one, four))
    c8 = ir.Constant(_i64, D8)
    entry = builder.block
    loop = builder.append_basic_block("density8.loop")
    scatter = builder.append_basic_block("density8.scatter")
    step = builder.append_basic_block("density8.next")
    done = builder.append_basic_block("density8.done")
    builder.branch(loop)
    builder.position_at_end(loop)
    k = builder.phi(_i64)
    sumv = builder.phi(vf)
    bits = builder.phi(_i64)
    k.add_incoming(ir.Constant(_i64, 0), entry)
    sumv.add_incoming(zero, entry)
    bits.add_incoming(ir.Constant(_i64, 0), entry)
    left = builder.sub(cnt, k)
    left = builder.select(builder.icmp_unsigned("<", left, c8), left, c8)
    live = builder.icmp_signed("<", lanes, splat(builder.trunc(left, _i32), vi))
    row = builder.add(at, k)
    rows, js = _lane_rows(builder, nbase, pkbase, row, left, jm32, v4, PACK * size, size)
    # rows l and l + 4 side by side, then the 4x4 transpose within each half
    c = [shuf(rows[lane], rows[lane + 4], list(range(8))) for lane in range(4)]
    t0, t1 = shuf(c[0], c[1], _LO), shuf(c[0], c[1], _HI)
    t2, t3 = shuf(c[2], c[3], _LO), shuf(c[2], c[3], _HI)
    xj, yj, zj = shuf(t0, t2, _A), shuf(t0, t2, _B), shuf(t1, t3, _A)
    if ghost:  # j mirrored across the walls in the entry's S bits (grid.mirror_point)
        ent = _entries(builder, nbase, row, live, vi, vb)
        xj, yj, zj = (_mirrored(builder, on, x, w) for on, x, w in
                      zip(_walls_on(builder, ent, jmask, vi), (xj, yj, zj), args[13:16]))
    dx = builder.fsub(XI, xj)
    dy = builder.fsub(YI, yj)
    dz = builder.fsub(ZI, zj)
    r2 = builder.call(fma, [dz, dz, builder.call(fma, [dx, dx, builder.fmul(dy, dy)])])
    # Wendland C2 without its constant (kernels.WendlandC2.w): (1 - q)^4 (1 + 4 q), q = r / h
    near = builder.fcmp_ordered("<", r2, H2)
    inside = builder.and_(near, live)
    # min(r2, h2) as a select: one vminps (llvm.minnum's NaN rule costs two more)
    q = builder.call(sqrt, [builder.fmul(builder.select(near, r2, H2), IH2)])
    d = builder.fsub(ONE, q)
    d2 = builder.fmul(d, d)
    w = builder.fmul(builder.fmul(d2, d2), builder.call(fma, [FOUR, q, ONE]))
    w = builder.select(inside, w, zero)
    news = builder.fadd(sumv, w)
    mb = builder.zext(builder.bitcast(inside, ir.IntType(D8)), _i64)
    newbits = builder.or_(bits, builder.shl(mb, k))
    # (a ghost's term: its particle's only)
    any_in = ir.Constant(_i1, 0) if ghost else builder.icmp_unsigned("!=", mb, ir.Constant(_i64, 0))
    builder.cbranch(any_in, scatter, step)
    builder.position_at_end(scatter)  # rho[j] += w, lane by lane (a j appears once per row)
    for lane, jl in enumerate(js):
        p = builder.inttoptr(builder.add(rbase, builder.mul(jl, ir.Constant(_i64, size))),
                             ir.PointerType(ft))
        old = builder.load(p)
        old.align = size
        st = builder.store(builder.fadd(old, builder.extract_element(w, ir.Constant(_i32, lane))),
                           p)
        st.align = size
    builder.branch(step)
    builder.position_at_end(step)
    kn = builder.add(k, c8)
    k.add_incoming(kn, step)
    sumv.add_incoming(news, step)
    bits.add_incoming(newbits, step)
    builder.cbranch(builder.icmp_unsigned("<", kn, cnt), loop, done)
    builder.position_at_end(done)
    total = _hsum8(builder, news)
    count = builder.call(_declare(module, "llvm.ctpop.i64", _i64, [_i64]), [newbits])
    return context.make_tuple(builder, signature.return_type, [total, count, newbits])


@intrinsic
def density8_3d(typingctx, pk, rho, nbr, at, cnt, xi, yi, zi, h2, ih2, one, four, jmask):
    ft = pk.dtype
    sig = types.Tuple((ft, types.uint64, types.uint64))(pk, rho, nbr, types.uint64, types.uint64,
                                                       *([ft] * 7), types.int64)
    return sig, _density8_codegen(False)


@intrinsic
def density8_3d_ghost(typingctx, pk, rho, nbr, at, cnt, xi, yi, zi, h2, ih2, one, four, jmask,
                      wx, wy, wz):
    ft = pk.dtype
    sig = types.Tuple((ft, types.uint64, types.uint64))(pk, rho, nbr, types.uint64, types.uint64,
                                                       *([ft] * 7), types.int64, ft, ft, ft)
    return sig, _density8_codegen(True)


# density8_3d(pk, rho, nbr, at, cnt, xi, yi, zi, h2, ih2, one, four, jmask) -> (sum, count,
# bits): Wendland C2's kernel sum (kernels.WendlandC2.w, without its constant) of (xi, yi, zi) over the
# entries nbr[at:at + cnt] (1 <= cnt <= D8_MAX_ROW) closer than sqrt(h2), each term also
# added to rho[j]; j's position is the first three slots of its row of the flat packed rows
# pk (layout.PACK slots a row). count: the entries closer than h; bit k of bits: entry
# k is. Lane by lane over the blocks, then a fixed tree over the lanes.
# density8_3d_ghost(..., jmask, wx, wy, wz): the same over wall-ghost entries (j | S <<
# JBITS): j's position mirrored across the walls (wx, wy, wz) in S, and nothing added to
# rho[j] (a ghost adds to its particle only).
