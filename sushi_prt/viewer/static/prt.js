/**
 * SH maths of the sushi-prt viewer, in the conventions of docs/extensions/SUSHI_prt/README.md.
 *
 * Real orthonormal SH with the Condon–Shortley phase (D3DX / DirectXSH, Dr.Jit's sh_eval),
 * coefficient index i = l² + l + m; "order n" means n² coefficients. A lighting signal is
 * (3, n²) row-major in a Float64Array: channel c, coefficient i at c·n² + i.
 *
 * Public names:
 * - shIndex(l, m), shEval(order, d): the basis at a unit direction, (n²,).
 * - shRotation(order, R): the (n², n²) rotation matrix of a row-major 3×3 rotation R, as
 *   sushi_prt.sh.basis.rotation_matrix builds it (Ivanic–Ruedenberg, no-CS band 1 (y, z, x),
 *   then S M S with S = diag((-1)^|m|)): shEval(R d) = M shEval(d), so M c are the
 *   coefficients of f ∘ R⁻¹.
 * - orthogonalShMatrix(order, Q): rotations and reflections (sushi_prt.sh.orthogonal):
 *   det Q = -1 gives diag((-1)^l) M(-Q).
 * - rotationY(degrees): R about +Y, counter-clockwise seen from above (runtime.lighting).
 * - rotateSignal(signal, order, M), signalTimesMatrix(signal, order, M): M L and L M per channel.
 * - directionalLight(direction, rgb, order): sushi_prt.sh.lights.directional_light.
 * - hannWindow(order), applyWindow(signal, order, weights).
 * - keyCoefficients(keys, w), trackPosition(track, t), blendCoefficients(...):
 *   sushi_prt.runtime.blend's rules.
 * - halfToFloat(bits): IEEE binary16 bit patterns to float32 values.
 */

export function shIndex(l, m) {
  return l * l + l + m;
}

// ---------------------------------------------------------------------------------------------
// Evaluation (the recurrence of sushi_prt.sh.basis.eval_basis_generic)
// ---------------------------------------------------------------------------------------------

const legendreCache = new Map();

function legendreConstants(order) {
  let constants = legendreCache.get(order);
  if (constants) return constants;
  const diag = [];
  let nmm = 1.0 / Math.sqrt(4.0 * Math.PI);
  for (let m = 0; m < order; ++m) {
    if (m > 0) nmm *= -Math.sqrt((2.0 * m + 1.0) / (2.0 * m));
    diag.push(m === 0 ? nmm : Math.SQRT2 * nmm);
  }
  const a = [];
  const b = [];
  for (let m = 0; m < order; ++m) {
    const aRow = new Float64Array(order);
    const bRow = new Float64Array(order);
    if (m + 1 < order) aRow[m + 1] = Math.sqrt(2.0 * m + 3.0);
    for (let l = m + 2; l < order; ++l) {
      const den = l * l - m * m;
      aRow[l] = Math.sqrt((4.0 * l * l - 1.0) / den);
      bRow[l] = Math.sqrt((((l - 1) ** 2 - m * m) * (2.0 * l + 1.0)) / ((2.0 * l - 3.0) * den));
    }
    a.push(aRow);
    b.push(bRow);
  }
  constants = { diag, a, b };
  legendreCache.set(order, constants);
  return constants;
}

/** The SH basis (n²,) at the unit direction d = [x, y, z]. */
export function shEval(order, d) {
  const [x, y, z] = d;
  const { diag, a, b } = legendreConstants(order);
  const out = new Float64Array(order * order);
  let cosM = 1.0;
  let sinM = 0.0;
  for (let m = 0; m < order; ++m) {
    if (m === 1) {
      cosM = x;
      sinM = y;
    } else if (m > 1) {
      const c = x * cosM - y * sinM;
      sinM = x * sinM + y * cosM;
      cosM = c;
    }
    let prev2 = 0.0;
    let prev1 = diag[m];
    for (let l = m; l < order; ++l) {
      if (l === m + 1) {
        prev2 = prev1;
        prev1 = a[m][l] * prev1 * z;
      } else if (l > m + 1) {
        const next = a[m][l] * z * prev1 - b[m][l] * prev2;
        prev2 = prev1;
        prev1 = next;
      }
      if (m === 0) {
        out[shIndex(l, 0)] = prev1;
      } else {
        out[shIndex(l, m)] = prev1 * cosM;
        out[shIndex(l, -m)] = prev1 * sinM;
      }
    }
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// Rotation (sushi_prt.sh.basis.rotation_matrix, Ivanic–Ruedenberg with the 1998 errata)
// ---------------------------------------------------------------------------------------------

/**
 * SH rotation matrix (n², n²), row-major Float64Array, of the row-major 3×3 rotation r
 * (9 numbers). Block diagonal; shEval(R d) = M shEval(d).
 */
export function shRotation(order, r) {
  const size = order * order;
  const out = new Float64Array(size * size);
  out[0] = 1.0;
  if (order === 1) return out;
  const perm = [1, 2, 0]; // band-1 functions are (y, z, x) without the CS phase
  const band1 = new Float64Array(9);
  for (let i = 0; i < 3; ++i) {
    for (let j = 0; j < 3; ++j) band1[i * 3 + j] = r[perm[i] * 3 + perm[j]];
  }
  const bands = [Float64Array.of(1.0), band1];
  for (let l = 2; l < order; ++l) bands.push(irBand(l, band1, bands[l - 1]));
  for (let l = 0; l < order; ++l) {
    const block = bands[l];
    const width = 2 * l + 1;
    const lo = l * l;
    for (let i = 0; i < width; ++i) {
      const si = Math.abs(i - l) % 2 ? -1.0 : 1.0;
      for (let j = 0; j < width; ++j) {
        const sj = Math.abs(j - l) % 2 ? -1.0 : 1.0;
        out[(lo + i) * size + lo + j] = si * sj * block[i * width + j];
      }
    }
  }
  return out;
}

/** Band l (2l+1)² of the recurrence from band 1 and band l-1 (no CS phase), row-major. */
function irBand(l, r1, prev) {
  const width = 2 * l + 1;
  const pw = 2 * l - 1; // width of band l-1
  const R1 = (i, j) => r1[(i + 1) * 3 + (j + 1)];
  const Rp = (a, b) => prev[(a + l - 1) * pw + (b + l - 1)];
  // P_i(a, b): a in -(l-1)..(l-1) (else 0), b in -l..l
  const P = (i, a, b) => {
    if (Math.abs(a) > l - 1) return 0.0;
    if (b === l) return R1(i, 1) * Rp(a, l - 1) - R1(i, -1) * Rp(a, -l + 1);
    if (b === -l) return R1(i, 1) * Rp(a, -l + 1) + R1(i, -1) * Rp(a, l - 1);
    return R1(i, 0) * Rp(a, b);
  };
  const out = new Float64Array(width * width);
  for (let m = -l; m <= l; ++m) {
    const am = Math.abs(m);
    const d0 = m === 0 ? 1.0 : 0.0;
    for (let n = -l; n <= l; ++n) {
      const denom = Math.abs(n) === l ? 2.0 * l * (2.0 * l - 1.0) : (l + n) * (l - n);
      const u = Math.sqrt(((l + m) * (l - m)) / denom);
      const v = 0.5 * Math.sqrt(((1.0 + d0) * (l + am - 1.0) * (l + am)) / denom) * (1.0 - 2.0 * d0);
      const w = -0.5 * Math.sqrt((Math.max(l - am - 1.0, 0.0) * (l - am)) / denom) * (1.0 - d0);
      let value = 0.0;
      if (u !== 0.0) value += u * P(0, m, n);
      if (v !== 0.0) {
        let V;
        if (m === 0) V = P(1, 1, n) + P(-1, -1, n);
        else if (m > 0) {
          const d1 = m === 1 ? 1.0 : 0.0;
          V = P(1, m - 1, n) * Math.sqrt(1.0 + d1) - P(-1, -m + 1, n) * (1.0 - d1);
        } else {
          const d1 = m === -1 ? 1.0 : 0.0;
          V = P(1, m + 1, n) * (1.0 - d1) + P(-1, -m - 1, n) * Math.sqrt(1.0 + d1);
        }
        value += v * V;
      }
      if (w !== 0.0) {
        const W = m > 0 ? P(1, m + 1, n) + P(-1, -m - 1, n) : P(1, m - 1, n) - P(-1, -m + 1, n);
        value += w * W;
      }
      out[(m + l) * width + (n + l)] = value;
    }
  }
  return out;
}

function det3(q) {
  return (
    q[0] * (q[4] * q[8] - q[5] * q[7]) -
    q[1] * (q[3] * q[8] - q[5] * q[6]) +
    q[2] * (q[3] * q[7] - q[4] * q[6])
  );
}

/** SH matrix of an orthogonal 3×3 Q (row-major): a rotation, or a reflection (det -1). */
export function orthogonalShMatrix(order, q) {
  if (det3(q) > 0) return shRotation(order, q);
  const m = shRotation(
    order,
    q.map((v) => -v),
  );
  const size = order * order;
  for (let l = 1; l < order; l += 2) {
    for (let i = l * l; i < (l + 1) * (l + 1); ++i) {
      for (let j = 0; j < size; ++j) m[i * size + j] = -m[i * size + j];
    }
  }
  return m;
}

/** Rotation by `degrees` about +Y (counter-clockwise seen from above), row-major 3×3. */
export function rotationY(degrees) {
  const t = (degrees * Math.PI) / 180.0;
  const c = Math.cos(t);
  const s = Math.sin(t);
  return [c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c];
}

/** M L per channel: signal (3, n²), M (n², n²) row-major; a new signal. */
export function rotateSignal(signal, order, m) {
  const n2 = order * order;
  const out = new Float64Array(3 * n2);
  for (let c = 0; c < 3; ++c) {
    for (let i = 0; i < n2; ++i) {
      let sum = 0.0;
      const row = i * n2;
      for (let j = 0; j < n2; ++j) sum += m[row + j] * signal[c * n2 + j];
      out[c * n2 + i] = sum;
    }
  }
  return out;
}

/** L M per channel (row vector times M): the lighting of an instance, L' = M(Q)ᵀ L. */
export function signalTimesMatrix(signal, order, m) {
  const n2 = order * order;
  const out = new Float64Array(3 * n2);
  for (let c = 0; c < 3; ++c) {
    for (let j = 0; j < n2; ++j) {
      let sum = 0.0;
      for (let i = 0; i < n2; ++i) sum += signal[c * n2 + i] * m[i * n2 + j];
      out[c * n2 + j] = sum;
    }
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// Lights and windows (sushi_prt.sh.lights, sushi_prt.sh.projection)
// ---------------------------------------------------------------------------------------------

/** Funk–Hecke weights A_l = 2π ∫₀¹ t P_l(t) dt of max(t, 0), l = 0 .. order-1. */
export function convolutionWeights(order) {
  const out = new Float64Array(order);
  for (let l = 0; l < order; ++l) {
    if (l === 0) out[l] = Math.PI;
    else if (l === 1) out[l] = (2.0 * Math.PI) / 3.0;
    else if (l % 2 === 1) out[l] = 0.0;
    else {
      // ∫₀¹ t P_l = (-1)^(l/2+1) l! / (2^l ((l/2)!)² (l-1)(l+2))
      const h = l / 2;
      let ratio = 1.0; // l! / (2^l (h!)²) = C(l, h) / 2^l
      for (let k = 1; k <= h; ++k) ratio *= (h + k) / (4.0 * k);
      const sign = h % 2 === 0 ? -1.0 : 1.0;
      out[l] = (2.0 * Math.PI * sign * ratio) / ((l - 1) * (l + 2));
    }
  }
  return out;
}

/** Directional light (3, n²) towards `direction` with linear RGB `rgb` (D3DX normalisation:
 * π Y(d) rgb / Σ_{l<n} A_l (2l+1)/(4π)), as sushi_prt.sh.lights.directional_light. */
export function directionalLight(direction, rgb, order) {
  const len = Math.hypot(direction[0], direction[1], direction[2]);
  const d = direction.map((v) => v / len);
  const weights = convolutionWeights(order);
  let cosWeight = 0.0;
  for (let l = 0; l < order; ++l) cosWeight += (weights[l] * (2 * l + 1)) / (4.0 * Math.PI);
  const y = shEval(order, d);
  const n2 = order * order;
  const out = new Float64Array(3 * n2);
  for (let c = 0; c < 3; ++c) {
    for (let i = 0; i < n2; ++i) out[c * n2 + i] = rgb[c] * (Math.PI / cosWeight) * y[i];
  }
  return out;
}

/** Hann per-band weights w_l = (1 + cos(π l / n)) / 2. */
export function hannWindow(order) {
  const out = new Float64Array(order);
  for (let l = 0; l < order; ++l) out[l] = 0.5 * (1.0 + Math.cos((Math.PI * l) / order));
  return out;
}

/** signal (3, n²) with band l scaled by weights[l], in place; returns it. */
export function applyWindow(signal, order, weights) {
  const n2 = order * order;
  for (let c = 0; c < 3; ++c) {
    for (let l = 0; l < order; ++l) {
      for (let i = l * l; i < (l + 1) * (l + 1); ++i) signal[c * n2 + i] *= weights[l];
    }
  }
  return signal;
}

// ---------------------------------------------------------------------------------------------
// Blend keys and tracks (sushi_prt.runtime.blend)
// ---------------------------------------------------------------------------------------------

/** Key coefficients (K,) of blend position w in [0, K-1] (clamped). */
export function keyCoefficients(keys, w) {
  const c = new Float64Array(keys);
  if (keys === 1) {
    c[0] = 1.0;
    return c;
  }
  const position = Math.min(Math.max(w, 0.0), keys - 1);
  const low = Math.min(Math.floor(position), keys - 2);
  const frac = position - low;
  c[low] = 1.0 - frac;
  c[low + 1] = frac;
  return c;
}

/** A track's blend position at time t: linear between keyframes, held outside, or looped. */
export function trackPosition(track, t) {
  const { times, weights, loop } = track;
  const last = times.length - 1;
  if (loop && last > 0) {
    const period = times[last] - times[0];
    if (period > 0) {
      const shifted = (t - times[0]) % period;
      t = times[0] + (shifted < 0 ? shifted + period : shifted);
    }
  }
  if (t <= times[0]) return weights[0];
  if (t >= times[last]) return weights[last];
  let k = 0;
  while (k < last - 1 && t >= times[k + 1]) ++k;
  const f = (t - times[k]) / (times[k + 1] - times[k]);
  return weights[k] + f * (weights[k + 1] - weights[k]);
}

/** Key coefficients (K,): explicit [a, b, w] (c_a = 1 - w, c_b = w), else the track at
 * `time` (0 when null), else key 0 (sushi_prt.runtime.blend.coefficients_of). */
export function blendCoefficients(keys, explicit, track, time) {
  if (explicit) {
    const [a, b, w] = explicit;
    if (!(a >= 0 && a < keys && b >= 0 && b < keys)) {
      throw new Error(`blend [${a}, ${b}, ${w}]: keys must be in 0..${keys - 1}`);
    }
    const c = new Float64Array(keys);
    c[a] += 1.0 - w;
    c[b] += w;
    return c;
  }
  if (track) return keyCoefficients(keys, trackPosition(track, time ?? 0.0));
  return keyCoefficients(keys, 0.0);
}

// ---------------------------------------------------------------------------------------------
// Numbers
// ---------------------------------------------------------------------------------------------

/** IEEE binary16 bit patterns (Uint16Array) to a Float32Array. */
export function halfToFloat(bits) {
  const out = new Float32Array(bits.length);
  for (let k = 0; k < bits.length; ++k) {
    const h = bits[k];
    const sign = h & 0x8000 ? -1.0 : 1.0;
    const exponent = (h >> 10) & 0x1f;
    const mantissa = h & 0x3ff;
    if (exponent === 0) out[k] = sign * mantissa * 2 ** -24;
    else if (exponent === 31) out[k] = mantissa ? NaN : sign * Infinity;
    else out[k] = sign * (1.0 + mantissa / 1024.0) * 2 ** (exponent - 15);
  }
  return out;
}
