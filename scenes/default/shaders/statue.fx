// Statue: translucent marble, per channel, with strong self-shadowing; an indoor blocker of the
// floor (0, 1) and of the banners (14, 15). The talk's statue animation: its receiver materials
// compute the subsurface transfer of the full-scale model (2 outdoor, 3 indoor: Jensen et al.'s
// measured marble, per mm) and of a small-scale model (4 outdoor, 5 indoor: the same marble
// for the model at 12 % of its size, i.e. sigma_s' and sigma_a times 0.12, since the scene's
// length scale is fixed); the scene file's `blend` keys [[2, 3], [4, 5]] and its track LERP the
// two at run time. The full-scale materials share their simulations with the pedestal
// (receivers of 2 and 3, they shadow each other); in the small-scale ones it is a blocker.
// Each set is CPCA-compressed in the second pass: the talk's PCAWeightVectors(7), 16 clusters,
// Sloan et al.'s high-quality CPCA, 11.5x smaller than float32 at 0.55-0.72 % relative RMS
// relit error (README, "CPCA").
/*PRT
PrtReceiver2 SHOrder(6) Rays(1024) Spectral(1) SSS(1) ScatteringCoef(2.19, 2.62, 3.00)
             AbsorptionCoef(0.0021, 0.0041, 0.0071) Refraction(1.5)
             PCAWeightVectors(7) PCAClusters(16) HighQualityCPCA(1)
PrtReceiver3 SHOrder(6) Rays(1024) Spectral(1) SSS(1) ScatteringCoef(2.19, 2.62, 3.00)
             AbsorptionCoef(0.0021, 0.0041, 0.0071) Refraction(1.5)
             PCAWeightVectors(7) PCAClusters(16) HighQualityCPCA(1)
// small scale: 0.12 x the coefficients above
PrtReceiver4 SHOrder(6) Rays(1024) Spectral(1) SSS(1) ScatteringCoef(0.2628, 0.3144, 0.36)
             AbsorptionCoef(0.000252, 0.000492, 0.000852) Refraction(1.5)
             PCAWeightVectors(7) PCAClusters(16) HighQualityCPCA(1)
PrtReceiver5 SHOrder(6) Rays(1024) Spectral(1) SSS(1) ScatteringCoef(0.2628, 0.3144, 0.36)
             AbsorptionCoef(0.000252, 0.000492, 0.000852) Refraction(1.5)
             PCAWeightVectors(7) PCAClusters(16) HighQualityCPCA(1)
PrtBlocker0
PrtBlocker1
PrtBlocker14
PrtBlocker15
*/

float4 main(float4 prt : COLOR0) : COLOR { return prt; }
