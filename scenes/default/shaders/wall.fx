// The left wall, a piece of the hall's shell (which is symmetric about x = 0: its left half is
// baked, the right half drawn as mirrored instances). Outdoor (PRT material 6): simulated with
// the other left-half pieces (back wall, roof) as receivers and the right half's blocker-only
// stand-ins, so the mirrored instances are exact. Indoor (7): alone, no blocker, so the torches
// reach its inner side. An outdoor-only blocker of the floor (0) and of the statue (2, 4).
/*PRT
PrtReceiver6 SHOrder(4) Rays(1024) DiffuseCoef(cPlaster)
PrtReceiver7 SHOrder(4) Rays(256) DiffuseCoef(cPlaster)
PrtBlocker0 DiffuseCoef(cPlaster)
PrtBlocker2
PrtBlocker4
*/

float3 cPlaster <string UIWidget = "Color";> = {0.75, 0.7, 0.62};

float4 main(float4 prt : COLOR0) : COLOR { return prt; }
