// The left half of the gabled roof, with its two skylights: the talk's symmetric piece. The
// whole roof is concave from below, so each half shadows the other's inner side: outdoor (PRT
// material 6) the left half is simulated with the right half's blocker-only stand-in (and the
// other shell pieces), then drawn again mirrored (x -> -x) as the right half. Indoor (9): alone,
// no blocker, so the torches' light reaches its inner side. An outdoor-only blocker of the
// floor (0) and of the statue (2, 4): the sun reaches them through the openings.
/*PRT
PrtReceiver6 SHOrder(4) Rays(1024) DiffuseCoef(cTimber)
PrtReceiver9 SHOrder(4) Rays(256) DiffuseCoef(cTimber)
PrtBlocker0 DiffuseCoef(cTimber)
PrtBlocker2
PrtBlocker4
*/

float3 cTimber <string UIWidget = "Color";> = {0.55, 0.42, 0.3};

float4 main(float4 prt : COLOR0) : COLOR { return prt; }
