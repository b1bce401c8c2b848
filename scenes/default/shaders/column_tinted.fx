// The column with the bluish stone: column.fx's materials with their own PRT indices (12
// outdoor, 13 indoor), so the baked column of materials 10 and 11 stays alone in its
// simulations and its instances stay exact (an instance's transfer would carry a neighbour's
// shadow along with its rotation).
/*PRT
PrtReceiver12 SHOrder(4) Rays(512) Spectral(1) DiffuseCoef(cStone)
PrtReceiver13 SHOrder(4) Rays(512) Spectral(1) DiffuseCoef(cStone)
PrtBlocker0 DiffuseCoef(cStone)
*/

float3 cStone <string UIWidget = "Color";> = {0.82, 0.8, 0.76};

float4 main(float4 prt : COLOR0) : COLOR { return prt; }
